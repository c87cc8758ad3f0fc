"""Run presets and how a config file is laid over one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gpnet_datagen.schemas.config import RunConfig

PRESETS: dict[str, dict[str, Any]] = {
    # a few minutes on 2 cores
    "mini": {
        "annotation": {"stable_poses": {"max_poses": 5}, "sampling": {"target_grasps": 50}},
        "cameras": {"views_per_pose": 5},
        "scenes": {"views_per_scene": 5},
    },
    # the SPEC's numbers
    "paper": {},
}
PRESET_MAX_OBJECTS = {"mini": 8, "paper": None}


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` laid over ``base``, section by section."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def read_config_file(path: Path) -> dict[str, Any]:
    """The mapping in a YAML or JSON file; ``ValueError`` saying where a file does not parse
    (``OSError`` where it cannot be read)."""
    text = path.read_text()
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:  # not a ValueError: said as one, with its place
            raise ValueError(f"not valid YAML: {' '.join(str(err).split())}") from err
    else:
        import json

        data = json.loads(text)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: the config must be a mapping of sections, not {type(data).__name__}"
        )
    return data


def build_config(preset: str, path: Path | None) -> RunConfig:
    """The preset's config with the file's values laid over it (validated; raises
    ``pydantic.ValidationError`` naming the field)."""
    data = PRESETS[preset]
    if path is not None:
        data = merge(data, read_config_file(path))
    return RunConfig.model_validate(data)
