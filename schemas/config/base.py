"""The base of every configuration section, and the digest of a whole config."""

from __future__ import annotations

import hashlib
import json

from pydantic import BaseModel, ConfigDict


class FrozenModel(BaseModel):
    """A configuration section: frozen, and an unknown key is refused, so a typo fails loudly."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def canonical_digest(model: BaseModel) -> str:
    """SHA-256 of ``model``'s canonical JSON: its JSON dump, keys sorted, no spaces (stable
    across runs and machines; fields excluded from the dump are left out)."""
    text = json.dumps(model.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
