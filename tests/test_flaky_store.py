"""A flaky object store: moto's S3 server on loopback behind a proxy (tests/flaky_proxy.py)
that answers some requests with 503 SlowDown, 500, 403 or a reset connection, or stops
answering altogether; the store's operations, and whole runs on a local Ray, through it."""

from __future__ import annotations

import logging
import re
import shutil
from pathlib import Path

import pytest
from flaky_proxy import FlakyProxy

from conftest import CATALOGUE, moto_s3, ray_in_process
from gpnet_datagen.datagen.cli import _retried_line
from gpnet_datagen.datagen.retry_causes import CAUSES, STORE_UNREACHABLE
from gpnet_datagen.schemas.config import RetryConfig, RunConfig
from gpnet_datagen.schemas.errors import StoreUnreachable
from gpnet_datagen.storage.checks.data_digest import data_digest
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.store import get_bytes, open_store, set_bytes

BUCKET = "flaky"  # moto keeps buckets per process: a name of this module's own
AWS = {
    "AWS_ACCESS_KEY_ID": "test",
    "AWS_SECRET_ACCESS_KEY": "test",
    "AWS_DEFAULT_REGION": "us-east-1",
}
CONFIG = {
    "annotation": {"sampling": {"target_grasps": 20}, "stable_poses": {"max_poses": 1}},
    "cameras": {"views_per_pose": 2},
}
OBJECTS = ("001", "005")
OBJECT_WRITE = re.compile(r"/objects/[^/]+/")  # a key in an object's own group


@pytest.fixture(scope="module")
def moto():
    """moto's S3 server on loopback with the bucket ``flaky``; yields its endpoint. The
    credentials are in this process's environment, which Ray's workers inherit."""
    with moto_s3(AWS, BUCKET) as endpoint:
        yield endpoint


@pytest.fixture(scope="module")
def local_ray(moto):
    """Ray of 2 CPUs in this process, on loopback, started once for every run here (a run
    uses the Ray its process holds), its workers kept between runs; its shutdown stops it."""
    with ray_in_process(2) as ray:
        yield ray


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("flaky") / "meshes"
    for name in OBJECTS:
        shutil.copytree(CATALOGUE / name, folder / name)
    return folder


def direct(endpoint: str) -> dict:
    return {"client_kwargs": {"endpoint_url": endpoint}}


def run_through(endpoint: str, url: str, catalogue: Path, retry=RetryConfig(), **options):
    """The driver's run of ``catalogue`` into ``url`` at the S3 ``endpoint``, retrying as
    ``retry`` says (the config's storage section); ``options`` go to ``run``."""
    from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
    from gpnet_datagen.datagen.driver import run

    config = RunConfig.model_validate(
        {**CONFIG, "storage": {"endpoint_url": endpoint, "retry": retry}}
    )
    listed = resolve_catalogue(str(catalogue))
    ids = object_ids(listed.entries)
    info = listed.info(listed.entries, ids)
    return run(listed.entries, ids, config, 0, url, catalogue=info, progress=False, **options)


@pytest.fixture(scope="module")
def undisturbed(moto, local_ray, catalogue) -> str:
    """The data digest of the run straight to moto."""
    url = f"s3://{BUCKET}/undisturbed.zarr"
    summary = run_through(moto, url, catalogue)
    assert summary.objects.ok == len(OBJECTS) and not summary.errors, summary.errors
    return data_digest(url, **direct(moto))


def test_transient_errors_are_retried_to_the_deadline_and_permanent_ones_are_not(moto, caplog):
    from gpnet_datagen.datagen.lease import Lease, lease_record

    url = f"s3://{BUCKET}/kinds.zarr"
    set_bytes(open_store(url, **direct(moto)), "present", b"x")
    retry = RetryConfig(deadline_s=0.5, backoff_s=0.01, backoff_max_s=0.05)
    proxy = FlakyProxy(moto)
    try:
        store = open_store(url, retry=retry, **direct(proxy.url))
        assert get_bytes(store, "present") == b"x"
        for kind in ("slowdown", "internal", "reset"):
            proxy.set_faults(**{kind: 1.0})
            with pytest.raises(StoreUnreachable, match="reading present"):
                get_bytes(store, "present")
            assert proxy.counts[kind] > 1, kind  # tried again, until the deadline
        proxy.set_faults(denied=1.0)
        with pytest.raises(PermissionError):
            get_bytes(store, "present")
        assert proxy.counts["denied"] == 1  # a 403 is an answer: asked once
        proxy.set_faults()
        assert get_bytes(store, "missing") is None  # so is a 404: the key is missing
        assert proxy.counts["forwarded"] == 2
        # a run's lease that cannot be removed at its end is left to go stale, with a warning
        lease = Lease(store)
        lease.acquire()
        proxy.go_down()
        with caplog.at_level(logging.WARNING, logger="gpnet_datagen.datagen.lease"):
            lease.release()
        assert "lease was not removed" in caplog.text
        proxy.heal()
        assert (lease_record(store) or {}).get("owner") == lease.owner
    finally:
        proxy.close()


def test_a_flaky_store_costs_only_time(moto, local_ray, catalogue, undisturbed):
    proxy = FlakyProxy(moto, seed=0, slowdown=0.05, internal=0.05, reset=0.05, delay_s=0.005)
    url = f"s3://{BUCKET}/flaky.zarr"
    try:
        retry = RetryConfig(deadline_s=60, backoff_s=0.02, backoff_max_s=0.5)
        summary = run_through(proxy.url, url, catalogue, retry=retry)
    finally:
        proxy.close()
    # each kind of fault happened, and the run went past them all to the same bytes
    assert all(proxy.counts[kind] > 0 for kind in ("slowdown", "internal", "reset", "forwarded"))
    assert summary.objects.ok == len(OBJECTS) and not summary.errors, summary.errors
    # every fault was met by the store's own retries, within the deadline: no task run again
    assert "the store did not answer: 0" in _retried_line(summary.objects.retried)
    assert data_digest(url, **direct(moto)) == undisturbed


class HealAfterTaskErrors(logging.Handler):
    """Heals ``proxy`` once the driver has logged ``count`` task errors (its "task failed"
    warning, after Ray's retries), so that the run's end (its lease's release) and the
    resume find the store answering again."""

    def __init__(self, proxy: FlakyProxy, count: int) -> None:
        super().__init__(logging.WARNING)
        self.proxy, self.count, self.seen = proxy, count, 0

    def emit(self, record: logging.LogRecord) -> None:
        if "task failed" in record.getMessage():
            self.seen += 1
            if self.seen == self.count:
                self.proxy.heal()


def test_a_store_down_past_the_deadline_fails_the_tasks_and_resume_finishes(
    moto, local_ray, catalogue, undisturbed
):
    proxy = FlakyProxy(moto)
    # down from the first write into an object's group: the run's start went through
    proxy.go_down(when=lambda method, path: method == "PUT" and bool(OBJECT_WRITE.search(path)))
    healer = HealAfterTaskErrors(proxy, len(OBJECTS))
    driver_log = logging.getLogger("gpnet_datagen.datagen.driver")
    driver_log.addHandler(healer)
    url = f"s3://{BUCKET}/down.zarr"
    try:
        retry = RetryConfig(deadline_s=1, backoff_s=0.05, backoff_max_s=0.5)
        failed = run_through(proxy.url, url, catalogue, retry=retry, max_retries=1)
        left = store_info(url, **direct(moto))
        resumed = run_through(proxy.url, url, catalogue, resume=True)
    finally:
        driver_log.removeHandler(healer)
        proxy.close()
    assert proxy.counts["refused"] > 0 and healer.seen == len(OBJECTS)
    # task errors, each the store's: nothing committed, not even as a failed object
    assert sorted(oid for oid, _ in failed.objects.errors) == list(OBJECTS)
    assert all("StoreUnreachable" in reason for _, reason in failed.objects.errors)
    assert failed.objects.ok == failed.objects.failed == 0
    # each task was run again once (max_retries=1) for the store's silence, and said so
    assert sorted(failed.objects.retried[STORE_UNREACHABLE]) == list(OBJECTS)
    said = _retried_line(failed.objects.retried)
    assert f"the store did not answer: {len(OBJECTS)} (001, 005)" in said, said
    assert said.count(": 0") == len(CAUSES) - 1, said  # no other cause
    assert left["objects_ok"] == left["objects_failed"] == 0
    assert resumed.objects.ok == len(OBJECTS) and not resumed.errors, resumed.errors
    assert data_digest(url, **direct(moto)) == undisturbed
