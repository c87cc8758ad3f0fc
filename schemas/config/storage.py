"""The ``storage`` section: how to reach an S3-compatible service. Not part of the dataset."""

from __future__ import annotations

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel


class RetryConfig(FrozenModel):
    """How each read and write of an object store (the run's store, the collision cache, the
    lease) is tried again after a transient error: a 503 SlowDown, another 5xx, a reset or
    refused connection, a timeout. A permanent error (403, a missing bucket, a bad request)
    is raised at once, a missing key is an answer (none), never retried."""

    deadline_s: float = Field(
        120.0,
        gt=0,
        description="Seconds from an operation's first try after which it is not tried "
        "again: it fails with StoreUnreachable, which fails the task (retried by Ray, then "
        "reported as a task error, never committed as the object's failure: --resume does "
        "it later). A try under way when the deadline passes is let finish (S3 clients "
        "give up on one after 15 s of silence).",
    )
    backoff_s: float = Field(
        0.1,
        gt=0,
        description="Bound of the first pause, in seconds: pause k is drawn uniformly in "
        "[0, min(backoff_max_s, backoff_s * 2**k)] (exponential backoff with full jitter, so "
        "that many workers do not retry in step).",
    )
    backoff_max_s: float = Field(5.0, gt=0, description="The largest bound of a pause, seconds.")


class StorageConfig(FrozenModel):
    """How to reach an S3-compatible service (MinIO, Ceph, R2) that holds the store or the
    catalogue, and where a shared cache of collision bodies lives. Where the data lives is
    not part of the dataset: this section is left out of the config digest and the run
    manifest. Credentials are never set here: they come from the usual AWS variables or
    files, on every node."""

    endpoint_url: str | None = Field(
        None, description="Endpoint of an S3-compatible service, e.g. http://minio:9000."
    )
    region: str | None = Field(None, description="Region name, where the service needs one.")
    retry: RetryConfig = Field(
        RetryConfig(),
        description="Retries of the reads and writes of an object store (local stores are "
        "not retried); S3 clients' own retries are off, so these alone apply.",
    )
    collision_cache: str | None = Field(
        None,
        description="A store (path or fsspec URL) of collision bodies shared between runs: a "
        "decomposition made once serves every later run over the same meshes (SPEC §11).",
    )

    def options_for(self, url: str) -> dict[str, object]:
        """fsspec storage options for ``url``: the endpoint and region for ``s3://`` URLs,
        nothing for others."""
        if not url.startswith(("s3://", "s3a://")):
            return {}
        client = {"endpoint_url": self.endpoint_url, "region_name": self.region}
        client = {k: v for k, v in client.items() if v is not None}
        return {"client_kwargs": client} if client else {}
