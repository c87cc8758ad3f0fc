"""A store on S3 (moto's server on loopback), written by Ray workers in separate processes."""

from __future__ import annotations

import os

import numpy as np
import pytest

from conftest import catalogue_urdf, moto_s3, ray_in_process
from gpnet_datagen.datagen.task import process_object
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.writer import create_store
from gpnet_datagen.workers.mesh.mesh_io import read_bundle

CONFIG = RunConfig.model_validate(
    {
        "annotation": {"sampling": {"target_grasps": 20}, "stable_poses": {"max_poses": 1}},
        "cameras": {"views_per_pose": 2},
    }
)
OBJECTS = [(catalogue_urdf(i), f"{i:03d}") for i in (1, 5, 168)]


def worker_pid() -> int:
    return os.getpid()


@pytest.fixture
def s3():
    credentials = {
        "AWS_ACCESS_KEY_ID": "test",
        "AWS_SECRET_ACCESS_KEY": "test",
        "AWS_DEFAULT_REGION": "us-east-1",
    }
    with moto_s3(credentials, "datagen") as endpoint:
        yield {"key": "test", "secret": "test", "client_kwargs": {"endpoint_url": endpoint}}


@pytest.fixture
def ray_cluster():
    with ray_in_process(2) as ray:
        yield ray


def test_ray_workers_write_one_s3_store(s3, ray_cluster, tmp_path):
    url = "s3://datagen/run.zarr"
    create_store(url, CONFIG, 0, **s3)
    import sys

    ray_cluster.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    task = ray_cluster.remote(process_object)
    # the task carries each source's bytes: no worker opens a path of this process's disk
    bundles = [read_bundle(str(src), str(src)) for src, _ in OBJECTS]
    refs = [
        task.remote(b, oid, CONFIG, 0, url, s3)
        for b, (_, oid) in zip(bundles, OBJECTS, strict=True)
    ]
    commits = ray_cluster.get(refs)
    pids = ray_cluster.get([ray_cluster.remote(worker_pid).remote() for _ in range(4)])
    assert os.getpid() not in pids  # the writers were other processes
    assert [c.status for c in commits] == ["ok", "ok", "failed"]
    assert validate_store(url, **s3) == []
    info = store_info(url, **s3)
    assert info["objects_ok"] == 2 and info["failures"] == [
        {"object": "168", "reason": "non_finite_vertices"}
    ]
    # the same objects written here, serially, to a local store read back the same
    local = tmp_path / "local.zarr"
    create_store(local, CONFIG, 0)
    for bundle, (_, oid) in zip(bundles, OBJECTS, strict=True):
        process_object(bundle, oid, CONFIG, 0, str(local))
    remote, here = open_dataset(url, **s3), open_dataset(local)
    assert len(remote) == len(here) == info["views"]
    for i in range(len(here)):
        a, b = remote[i], here[i]
        np.testing.assert_array_equal(a.depth, b.depth)
        for name in a.labels:
            np.testing.assert_array_equal(a.labels[name], b.labels[name])
    # audit and report reach the S3 store with --endpoint-url, as info and validate do
    from gpnet_datagen.datagen.cli import main
    from gpnet_datagen.datagen.inspection.audit import run_audit

    endpoint = s3["client_kwargs"]["endpoint_url"]
    assert run_audit(url, 4, storage_options=s3).trials == run_audit(str(local), 4).trials
    assert main(["audit", url, "--sample", "4", "-q", "--endpoint-url", endpoint]) == 0
    page = tmp_path / "report"
    assert (
        main(["report", url, "--out", str(page), "--views", "2", "--endpoint-url", endpoint]) == 0
    )
    assert (page / "index.html").is_file()
