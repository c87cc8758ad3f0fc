"""The cluster path: a Ray head on loopback with token auth, a job submitted with the job API."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from conftest import free_port, installed_script, processes_under
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def ray_head():
    env = os.environ | {"RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run(
        [installed_script("ray"), "get-auth-token", "--generate"],
        env=env,
        check=True,
        capture_output=True,
    )
    temp = tempfile.mkdtemp(prefix="rayt-", dir="/tmp")  # short: it holds unix sockets
    gcs, dashboard = free_port(), free_port()
    subprocess.run(
        [
            installed_script("ray"),
            "start",
            "--head",
            "--node-ip-address=127.0.0.1",
            f"--port={gcs}",
            "--include-dashboard=true",
            "--dashboard-host=127.0.0.1",
            f"--dashboard-port={dashboard}",
            # not the default 52365: another head on this machine may hold it
            f"--dashboard-agent-listen-port={free_port()}",
            "--num-cpus=2",
            "--disable-usage-stats",
            f"--temp-dir={temp}",
        ],
        env=env,
        check=True,
        capture_output=True,
        timeout=180,
    )
    try:
        yield f"http://127.0.0.1:{dashboard}", (temp, f":{gcs} ")
    finally:
        # only the processes of this head: its session folder or its GCS port name them
        for pid in sorted(set(processes_under(temp)) | set(processes_under(f":{gcs} "))):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def listening_addresses(pids: set[int]) -> set[str]:
    """Addresses on which the processes ``pids`` accept TCP connections."""
    out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout
    found = set()
    for line in out.splitlines():
        owners = {int(p) for p in re.findall(r"pid=(\d+)", line)}
        if owners & pids:
            found.add(line.split()[3].rsplit(":", 1)[0])
    return found


def submit_when_ready(client, seconds: float = 120.0, **job) -> str:
    """``client.submit_job(**job)``, retried while the head's job agent has not yet
    registered (the dashboard answers 500 "No available agent to submit job, please try
    again later" for a while after ``ray start`` on a loaded machine), as a user's script
    must; any other error, or an agent still missing after ``seconds``, fails."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            return client.submit_job(**job)
        except RuntimeError as err:
            if "try again later" not in str(err) or time.monotonic() > deadline:
                raise
        time.sleep(1.0)


def test_job_submission_writes_a_valid_store(ray_head, tmp_path):
    head_url, markers = ray_head
    from ray.job_submission import JobStatus, JobSubmissionClient

    client = JobSubmissionClient(head_url)
    url = tmp_path / "job.zarr"
    # the job's shell has the head's PATH: the console script by its path, not by PATH
    datagen = installed_script("datagen")
    job = submit_when_ready(
        client,
        entrypoint=f"{datagen} run --preset mini --max-objects 2 --output {url} --address auto -q",
        runtime_env={"working_dir": str(REPO), "excludes": [".venv", ".git", "*.zarr"]},
    )
    deadline = time.monotonic() + 300
    status = client.get_job_status(job)
    while status not in {JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.STOPPED}:
        assert time.monotonic() < deadline, "the job did not finish in 5 minutes"
        time.sleep(1.0)
        status = client.get_job_status(job)
    logs = client.get_job_logs(job)
    assert status == JobStatus.SUCCEEDED, logs
    assert "store:" in logs
    assert store_info(url)["objects_ok"] == 2
    assert validate_store(url) == []
    # every port the cluster opened listens on loopback only
    pids = {pid for marker in markers for pid in processes_under(marker)}
    addresses = listening_addresses(pids)
    assert addresses and addresses <= {"127.0.0.1", "[::ffff:127.0.0.1]", "[::1]"}, addresses
