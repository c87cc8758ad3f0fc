"""A trained network's checkpoint: what inference needs, written by ``examples/train.py
--save`` and read by ``datagen evaluate --policy model`` (SPEC §13). Needs PyTorch.

A checkpoint is a ``torch.save`` of a plain dict (loaded with ``weights_only=True``, so a
checkpoint cannot run code): its format and version, the network's name and width, the input
scale and normalisation, the config digest of the store it was trained on, the steps, and the
weights.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.datagen.trials.network import FCN_RESNET50, NETWORK, build_network, predict

FORMAT = "gpnet-datagen-checkpoint"
VERSION = 1
# the network's input (SPEC §8): depth clipped to [near, far], jet-coloured, BGR, / 255
INPUT = {"transform": "jet", "near": 0.4, "far": 1.4, "channels": "bgr", "divide": 255.0}
# SPEC §14: the authors' input, matplotlib's jet as float RGB in [0, 1] (the default now)
GPNET_INPUT = {"transform": "jet", "near": 0.4, "far": 1.4, "channels": "rgb", "encoding": "gpnet"}
INPUTS = {"opencv": INPUT, "gpnet": GPNET_INPUT}  # by depth encoding
NETWORKS = (NETWORK, FCN_RESNET50)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used, with the reason."""


def save_checkpoint(
    path: str | Path,
    model: Any,
    channels: int,
    scale: float,
    config_digest: str,
    steps: int,
    *,
    network: str = NETWORK,
    depth_encoding: str = "gpnet",
) -> None:
    """Write ``model``'s checkpoint to ``path``: ``network`` one of :data:`NETWORKS`, its
    input the depth encoding it was trained on (``storage.loaders.transforms.encode_depth``)."""
    import torch

    from gpnet_datagen.storage.software import package_version

    torch.save(
        {
            "format": FORMAT,
            "version": VERSION,
            "network": network,
            "channels": int(channels),
            "scale": float(scale),
            "input": dict(INPUTS[depth_encoding]),
            "config_digest": config_digest,
            "steps": int(steps),
            "package_version": package_version(),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        },
        path,
    )


def read_checkpoint(data: bytes, name: str = "the checkpoint") -> dict[str, Any]:
    """The checkpoint's dict; :class:`CheckpointError` for one that is damaged, of another
    format or version, or of another network (and without PyTorch)."""
    try:
        import torch
    except ImportError:
        raise CheckpointError(
            "--policy model needs PyTorch: pip install 'gpnet-datagen[torch]'"
        ) from None
    try:
        content = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - pickle, zip and torch errors alike
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{name} does not load as a checkpoint: {first}") from None
    if not isinstance(content, dict) or content.get("format") != FORMAT:
        raise CheckpointError(
            f"{name} is not a gpnet-datagen checkpoint (a bare state_dict or another tool's: "
            "write one with examples/train.py --save)"
        )
    if content.get("version") != VERSION:
        raise CheckpointError(f"{name}: checkpoint version {content.get('version')}, not {VERSION}")
    if content.get("network") not in NETWORKS:
        raise CheckpointError(f"{name}: network {content.get('network')!r}, not one of {NETWORKS}")
    if content.get("input") not in INPUTS.values():
        raise CheckpointError(
            f"{name}: input {content.get('input')}, not one of {list(INPUTS.values())}"
        )
    check_fields(content, name)
    model = build_network(content["network"], int(content["channels"]))
    try:
        model.load_state_dict(content["state_dict"])
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(f"{name}: its weights do not fit the network: {err}") from None
    return content


# the fields inference reads, each with what it must be
FIELDS = {
    "channels": "a whole number >= 1",
    "scale": "a number in (0, 1]",
    "steps": "a whole number >= 0",
    "config_digest": "a string",
    "state_dict": "a dict of tensors",
}


def check_fields(content: dict[str, Any], name: str = "the checkpoint") -> None:
    """:class:`CheckpointError` naming the first field of :data:`FIELDS` that ``content``
    lacks or holds a value of another kind in (a hand-edited or another tool's dict)."""
    for field, wanted in FIELDS.items():
        if field not in content:
            raise CheckpointError(f"{name}: no `{field}` ({wanted}): not a checkpoint it can use")
        value = content[field]
        if not _field_fits(field, value):
            shown = repr(value) if field != "state_dict" else type(value).__name__
            raise CheckpointError(f"{name}: `{field}` is {shown[:60]}, not {wanted}")


def _field_fits(field: str, value: Any) -> bool:
    whole = isinstance(value, int) and not isinstance(value, bool)
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if field == "channels":
        return whole and value >= 1
    if field == "steps":
        return whole and value >= 0
    if field == "scale":
        return number and 0 < value <= 1
    if field == "config_digest":
        return isinstance(value, str)
    return isinstance(value, dict) and all(hasattr(v, "shape") for v in value.values())


def checkpoint_model(data: bytes) -> Any:
    """The model of ``workers.grasps.proposals.Model`` that the checkpoint's network makes: depth
    (H, W) float32 metres and intrinsics (3, 3) -> q (H, W) in [0, 1], quaternion (H, W, 4),
    width (H, W), at the input's resolution (the network's maps resized back by nearest
    neighbour)."""
    import cv2
    import torch

    from gpnet_datagen.storage.loaders.transforms import encode_depth, jet

    content = read_checkpoint(data)
    network = build_network(content["network"], int(content["channels"]))
    network.load_state_dict(content["state_dict"])
    authors_input = content["input"] == GPNET_INPUT
    network.eval()
    scale = float(content["scale"])

    def model(depth: np.ndarray, intrinsics: np.ndarray):
        height, width = depth.shape
        h, w = max(1, round(height * scale)), max(1, round(width * scale))
        small = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        if authors_input:
            image = torch.from_numpy(encode_depth(small, "gpnet", INPUT["near"], INPUT["far"]))
        else:
            image = torch.from_numpy(jet(small, INPUT["near"], INPUT["far"])).permute(2, 0, 1)
            image = image.float().div_(INPUT["divide"])
        with torch.no_grad():
            out = predict(network, image[None])
        q = torch.sigmoid(out["q_logit"][0]).numpy()
        quaternion = out["quaternion"][0].numpy()
        widths = out["width"][0].numpy()
        back = (width, height)
        q = cv2.resize(q, back, interpolation=cv2.INTER_NEAREST)
        widths = cv2.resize(widths, back, interpolation=cv2.INTER_NEAREST)
        quaternion = np.stack(
            [
                cv2.resize(quaternion[..., i], back, interpolation=cv2.INTER_NEAREST)
                for i in range(4)
            ],
            axis=-1,
        )
        return q, quaternion, widths

    return model
