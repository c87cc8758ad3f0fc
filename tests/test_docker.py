"""docker/: what can be checked without a Docker engine."""

from __future__ import annotations

import shlex
from pathlib import Path

import yaml

from gpnet_datagen.datagen.cli import main

DOCKER = Path(__file__).resolve().parents[1] / "docker"


def entry_args(command: str) -> list[str]:
    words = shlex.split(command)
    assert words[0] == "datagen"
    return words[1:]


def parses(args: list[str]) -> None:
    """The command line parses with our CLI (``--help`` proves the subcommand exists)."""
    import pytest

    with pytest.raises(SystemExit) as done:
        main([args[0], "--help"])
    assert done.value.code == 0
    from gpnet_datagen.datagen.cli import build_parser

    build_parser().parse_args(args)


def test_rayjob_runs_the_paper_preset_with_a_token_secret():
    job = yaml.safe_load((DOCKER / "rayjob.yaml").read_text())
    assert job["kind"] == "RayJob"
    args = entry_args(job["spec"]["entrypoint"])
    assert args[:3] == ["run", "--preset", "paper"] and "--address" in args
    parses(args)
    head = job["spec"]["rayClusterSpec"]["headGroupSpec"]
    env = {e["name"]: e for e in head["template"]["spec"]["containers"][0]["env"]}
    assert env["RAY_AUTH_MODE"]["value"] == "token"
    assert env["RAY_AUTH_TOKEN"]["valueFrom"]["secretKeyRef"]["name"] == "ray-auth-token"
    assert head["serviceType"] == "ClusterIP"  # nothing reachable from outside the cluster
    for group in [head, *job["spec"]["rayClusterSpec"]["workerGroupSpecs"]]:
        assert group["template"]["spec"]["securityContext"]["runAsNonRoot"] is True


def test_cluster_launcher_keeps_the_dashboard_on_loopback_and_shares_a_token():
    cluster = yaml.safe_load((DOCKER / "cluster.yaml").read_text())
    head = " ".join(cluster["head_start_ray_commands"])
    assert "--dashboard-host=127.0.0.1" in head
    assert "RAY_AUTH_MODE=token" in " ".join(cluster["docker"]["run_options"])
    assert "/home/ray/.ray/auth_token" in cluster["file_mounts"]


def test_dockerfile_pins_its_base_runs_as_non_root_and_drops_build_tools():
    text = (DOCKER / "Dockerfile").read_text()
    bases = [line.split()[1] for line in text.splitlines() if line.startswith("FROM ")]
    assert bases and all(":" in b and not b.endswith(":latest") for b in bases)
    runtime = text.rsplit("FROM ", 1)[1]  # the final stage
    assert "USER ray" in runtime and "build-essential" not in runtime
    assert 'ENTRYPOINT ["datagen"]' in runtime
    for folder in ("datagen", "workers", "schemas", "render", "storage"):
        assert f"COPY {folder} ./{folder}" in text
    # the package root (the public API) is the repository's own __init__.py
    copied = [line.split()[1:-1] for line in text.splitlines() if line.startswith("COPY ")]
    assert any("__init__.py" in files for files in copied)
    # the image installs the exact versions of constraints.txt, as the tests ran with
    build = text.split("FROM ")[1]
    assert any("constraints.txt" in files for files in copied)
    assert "pip wheel" in build and "-c constraints.txt" in build
    assert "-c /tmp/constraints.txt" in runtime
