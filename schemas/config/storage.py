"""The ``storage`` section: how to reach an S3-compatible service. Not part of the dataset."""

from __future__ import annotations

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel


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
