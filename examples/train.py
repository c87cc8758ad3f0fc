"""A reference training loop for GP-net-style per-pixel grasp proposals on a gpnet-datagen store.

    python examples/train.py STORE_URL [--scale 0.25] [--steps 1000] [--batch-size 8]
        [--workers 4] [--lr 1e-3] [--seed 0] [--val-every 100] [--device cpu]
        [--net reference|fcn-resnet50] [--loss balanced|gpnet] [--depth-encoding gpnet|opencv]

Views come through ``gpnet_datagen.torch_views`` and a multi-worker ``DataLoader``; train and
validation views are split by object (``Dataset.split``), so no object is in both. The input is
the jet-coloured depth (``storage.loaders.transforms.encode_depth``, 3 channels): by default the
authors' encoding, matplotlib's jet over 0.4-1.4 m as RGB (``--depth-encoding opencv``: the
OpenCV map of earlier versions); input and targets are downscaled by ``--scale`` together
(nearest neighbour, label pixels moved to their downscaled pixel). The network predicts, per
pixel, a grasp-quality logit, a unit quaternion and a width: a small encoder-decoder
(``--net reference``) or the authors' FCN-ResNet50 with their heads (``--net fcn-resnet50``,
untrained: no pretrained weights are fetched). The loss: binary cross-entropy on q at label
pixels and off-object pixels (as negatives), and, at positive pixels only,
0.1 x (1 - |r . r_hat|) + 0.1 x |w - w_hat|. ``--loss balanced`` (the reference network's
default) averages the positives' and the negatives' cross-entropy; ``--loss gpnet`` (the
FCN's default) takes the plain mean over every pixel with a label, as the authors' train.py.

Needs PyTorch, the optional extra: pip install 'gpnet-datagen[torch]'. ``--help`` works
without it.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import sys
import time
from collections.abc import Iterator, Sequence
from typing import Any

import cv2
import numpy as np

from gpnet_datagen import ViewSample, open_dataset, torch_views
from gpnet_datagen.datagen.trials import checkpoint, network
from gpnet_datagen.storage.loaders.transforms import DEPTH_ENCODINGS, encode_depth, jet

TORCH_HINT = "examples/train.py needs PyTorch: pip install 'gpnet-datagen[torch]'"
ROTATION_WEIGHT = 0.1
WIDTH_WEIGHT = 0.1
TARGET_KEYS = ("mask", "has_label", "q", "quaternion", "width")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line; needs no torch, so ``--help`` always works."""
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog=TORCH_HINT.replace("examples/train.py needs", "Needs"),
    )
    parser.add_argument("store", help="store URL: a path or s3://bucket/run.zarr")
    parser.add_argument("--scale", type=float, default=0.25, help="image downscale (0, 1]")
    parser.add_argument("--steps", type=int, default=1000, help="optimiser steps")
    parser.add_argument("--batch-size", type=int, default=8, help="views per batch")
    parser.add_argument("--workers", type=int, default=4, help="DataLoader worker processes")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    parser.add_argument("--seed", type=int, default=0, help="split, init and shuffle seed")
    parser.add_argument("--val-every", type=int, default=100, help="validate every K steps")
    parser.add_argument("--log-every", type=int, default=10, help="log every N steps")
    parser.add_argument("--val-fraction", type=float, default=0.1, help="objects for val")
    parser.add_argument("--test-fraction", type=float, default=0.1, help="objects held out")
    parser.add_argument("--val-views", type=int, default=256, help="most views validated")
    parser.add_argument("--channels", type=int, default=16, help="network base width")
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1")
    parser.add_argument(
        "--net", choices=tuple(network.NETS), default="reference",
        help="reference: the small encoder-decoder; fcn-resnet50: the authors' network",
    )  # fmt: skip
    parser.add_argument(
        "--loss", choices=("balanced", "gpnet"),
        help="q's cross-entropy: class-balanced, or the authors' plain mean (default: balanced "
        "for the reference network, gpnet for fcn-resnet50)",
    )  # fmt: skip
    parser.add_argument(
        "--depth-encoding", choices=DEPTH_ENCODINGS, default="gpnet",
        help="the network's input: the authors' matplotlib jet (RGB) or OpenCV's (BGR)",
    )  # fmt: skip
    parser.add_argument(
        "--save", default=None, help="write a checkpoint here (datagen evaluate --policy model)"
    )
    args = parser.parse_args(argv)
    if not 0 < args.scale <= 1:
        parser.error(f"--scale must be in (0, 1], got {args.scale}")
    if min(args.steps, args.batch_size, args.val_every, args.log_every) < 1:
        parser.error("--steps, --batch-size, --val-every and --log-every must be >= 1")
    if args.loss is None:
        args.loss = "gpnet" if args.net == network.FCN_RESNET50 else "balanced"
    return args


# ---- data -----------------------------------------------------------------------------------


def downscale(sample: ViewSample, scale: float) -> ViewSample:
    """The view at ``scale``: depth, mask and instance (H, W) -> (h, w) by nearest neighbour,
    label rows moved to the pixel their (u, v) falls in (positives written last, so they win a
    shared pixel), intrinsics (3, 3) scaled to match. A torch_views ``transform``."""
    if scale == 1:
        return sample
    height, width = sample.mask.shape
    h, w = max(1, round(height * scale)), max(1, round(width * scale))
    ratio = np.array([w / width, h / height])
    resize = functools.partial(cv2.resize, dsize=(w, h), interpolation=cv2.INTER_NEAREST)
    labels = sample.labels
    order = np.argsort(labels["q"], kind="stable")
    labels = {name: rows[order] for name, rows in labels.items()}
    uv = np.floor(labels["uv"] * ratio).astype(np.int32)
    labels["uv"] = np.minimum(uv, [w - 1, h - 1]).astype(np.int32)
    labels["tcp_uv"] = (labels["tcp_uv"] * ratio).astype(np.float32)
    return dataclasses.replace(
        sample,
        depth=resize(sample.depth),
        mask=resize(sample.mask.astype(np.uint8)).astype(bool),
        instance=resize(sample.instance),
        intrinsics=np.diag([ratio[0], ratio[1], 1.0]) @ sample.intrinsics,
        labels=labels,
    )


def collate(items: list[dict[str, Any]], depth_encoding: str = "gpnet") -> dict[str, Any]:
    """Batch of torch_views items -> ``image`` (B, 3, h, w) float32 jet colours in [0, 1]
    (``encode_depth``: RGB for ``gpnet``, OpenCV's BGR for ``opencv``), ``mask``/``has_label``
    (B, h, w) bool, ``q``/``width`` (B, h, w) float32, ``quaternion`` (B, h, w, 4) float32.
    Runs in the DataLoader workers."""
    import torch

    if depth_encoding == "opencv":  # as the script made it before, to the tensor's strides
        colours = np.stack([jet(item["depth"].numpy()) for item in items])
        image = torch.from_numpy(colours).permute(0, 3, 1, 2).float().div_(255.0)
    else:
        image = torch.from_numpy(
            np.stack([encode_depth(item["depth"].numpy(), depth_encoding) for item in items])
        )
    batch = {"image": image}
    batch.update({key: torch.stack([item[key] for item in items]) for key in TARGET_KEYS})
    return batch


def split_views(url: str, seed: int, val_fraction: float, test_fraction: float) -> dict:
    """Train/val/test view indices of the store, whole objects to one split."""
    fractions = (1.0 - val_fraction - test_fraction, val_fraction, test_fraction)
    return open_dataset(url).split(seed, fractions)


def make_loader(url: str, indices: np.ndarray, args: argparse.Namespace, shuffle: bool):
    """A DataLoader over views ``indices`` at ``args.scale`` with ``args.workers`` workers;
    batches as :func:`collate` makes them."""
    import torch

    views = torch_views(url, indices, functools.partial(downscale, scale=args.scale))
    return torch.utils.data.DataLoader(
        views,
        batch_size=args.batch_size,
        shuffle=shuffle,
        num_workers=args.workers,
        collate_fn=functools.partial(collate, depth_encoding=args.depth_encoding),
        persistent_workers=args.workers > 0,
        pin_memory=str(args.device).startswith("cuda"),
        generator=torch.Generator().manual_seed(args.seed),
    )


def forever(loader) -> Iterator[dict[str, Any]]:
    """The loader's batches, epoch after epoch."""
    while True:
        yield from loader


def to_device(batch: dict[str, Any], device: Any) -> dict[str, Any]:
    """Every tensor of the batch on ``device``."""
    return {key: value.to(device, non_blocking=True) for key, value in batch.items()}


# ---- model: the package's reference network (datagen evaluate loads its checkpoints) ----

build_model, build_network, predict = network.build_model, network.build_network, network.predict


# ---- loss -----------------------------------------------------------------------------------


def masked_mean(values, where):
    """Mean of ``values`` (B, h, w) over the bool ``where`` (B, h, w); 0 (with a gradient)
    where ``where`` is empty, never NaN."""
    where = where.to(values.dtype)
    return (values * where).sum() / where.sum().clamp(min=1.0)


def quality_loss(q_logit, q, has_label, balanced: bool = True):
    """Binary cross-entropy of ``q_logit`` (B, h, w) against ``q`` (B, h, w) at ``has_label``
    pixels (labels, and off-object pixels whose q is 0), class-balanced: the mean over the
    positives and the mean over the negatives, averaged. A view has tens of positive pixels
    and tens of thousands of negative ones (every off-object pixel); unbalanced, the loss is
    lowest for a network that says 0 everywhere. ``balanced=False``: the plain mean over the
    ``has_label`` pixels of the batch, as the authors' train.py (``_qual_loss_fn``)."""
    import torch.nn.functional as F

    bce = F.binary_cross_entropy_with_logits(q_logit, q, reduction="none")
    if not balanced:
        return masked_mean(bce, has_label)
    positive = has_label & (q > 0.5)
    return 0.5 * (masked_mean(bce, positive) + masked_mean(bce, has_label & ~positive))


def rotation_loss(quaternion, target, positive):
    """Mean of 1 - |r . r_hat| at ``positive`` pixels; quaternions (B, h, w, 4) unit length,
    so q and -q (the same rotation) score alike."""
    return masked_mean(1.0 - (quaternion * target).sum(-1).abs(), positive)


def width_loss(width, target, positive):
    """Mean L1 of ``width`` (B, h, w) against ``target`` (B, h, w) metres at ``positive``."""
    return masked_mean((width - target).abs(), positive)


def gpnet_loss(
    pred: dict[str, Any], batch: dict[str, Any], loss: str = "balanced"
) -> dict[str, Any]:
    """GP-net's loss of :func:`predict` outputs on a batch: scalar tensors ``loss`` (the total),
    ``q``, ``rotation`` and ``width``; positives are label pixels with q = 1. ``loss``:
    ``balanced`` (:func:`quality_loss` class-balanced) or ``gpnet`` (the authors' plain mean;
    without a positive in the batch their total is the cross-entropy alone, as here, where the
    other parts are then 0)."""
    positive = batch["has_label"] & (batch["q"] == 1)
    balanced = {"balanced": True, "gpnet": False}[loss]
    parts = {
        "q": quality_loss(pred["q_logit"], batch["q"], batch["has_label"], balanced),
        "rotation": rotation_loss(pred["quaternion"], batch["quaternion"], positive),
        "width": width_loss(pred["width"], batch["width"], positive),
    }
    total = parts["q"] + ROTATION_WEIGHT * parts["rotation"] + WIDTH_WEIGHT * parts["width"]
    return {"loss": total, **parts}


# ---- loop -----------------------------------------------------------------------------------


def train_step(model, optimiser, batch: dict[str, Any], loss: str = "balanced") -> dict[str, float]:
    """One optimiser step on a batch already on the model's device; the loss parts as floats."""
    model.train()
    optimiser.zero_grad(set_to_none=True)
    losses = gpnet_loss(predict(model, batch["image"]), batch, loss)
    losses["loss"].backward()
    optimiser.step()
    return {name: float(value.detach()) for name, value in losses.items()}


def evaluate(model, loader, device: Any, loss: str = "balanced") -> dict[str, float]:
    """Loss parts averaged over the loader's batches (weighted by views)."""
    import torch

    model.eval()
    sums: dict[str, float] = {}
    views = 0
    with torch.no_grad():
        for batch in loader:
            batch = to_device(batch, device)
            n = len(batch["image"])
            for name, value in gpnet_loss(predict(model, batch["image"]), batch, loss).items():
                sums[name] = sums.get(name, 0.0) + float(value) * n
            views += n
    return {name: total / max(views, 1) for name, total in sums.items()}


def format_losses(prefix: str, step: int, losses: dict[str, float]) -> str:
    """One log line: ``prefix step=N loss=... q=... rotation=... width=...``."""
    parts = " ".join(f"{name}={value:.5f}" for name, value in losses.items())
    return f"{prefix} step={step} {parts}"


def pick_views(indices: np.ndarray, limit: int) -> np.ndarray:
    """At most ``limit`` of ``indices``, evenly spread (validation on a big split)."""
    if len(indices) <= limit:
        return indices
    return indices[np.linspace(0, len(indices) - 1, limit).round().astype(int)]


def prepare(args: argparse.Namespace):
    """(model, optimiser, train loader, val loader or None, device) for ``args``; the split
    is by object, and at most ``args.val_views`` validation views are used."""
    import torch

    torch.manual_seed(args.seed)
    device = torch.device(args.device)
    splits = split_views(args.store, args.seed, args.val_fraction, args.test_fraction)
    if len(splits["train"]) == 0:
        raise ValueError(f"{args.store}: no training views (too few objects for the split)")
    val_views = pick_views(splits["val"], args.val_views)
    print(
        f"views: train {len(splits['train'])} val {len(val_views)} "
        f"(test {len(splits['test'])} held out), device {device}",
        flush=True,
    )
    train_loader = make_loader(args.store, splits["train"], args, shuffle=True)
    val_loader = make_loader(args.store, val_views, args, shuffle=False) if len(val_views) else None
    model = build_network(args.net, args.channels).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=args.lr)
    return model, optimiser, train_loader, val_loader, device


def train(args: argparse.Namespace) -> list[float]:
    """Train on the store ``args.store`` for ``args.steps`` steps, logging to stdout; returns
    the training loss of every step. Raises FloatingPointError on a non-finite loss.
    views/s counts loading and training, not validation."""

    model, optimiser, train_loader, val_loader, device = prepare(args)
    history: list[float] = []
    batches, tick, seen = forever(train_loader), time.perf_counter(), 0
    for step in range(1, args.steps + 1):
        batch = to_device(next(batches), device)
        losses = train_step(model, optimiser, batch, args.loss)
        if not math.isfinite(losses["loss"]):
            raise FloatingPointError(format_losses("non-finite loss at", step, losses))
        history.append(losses["loss"])
        seen += len(batch["image"])
        if step % args.log_every == 0 or step == args.steps:
            rate = seen / (time.perf_counter() - tick)
            print(format_losses("train", step, losses) + f" views/s={rate:.1f}", flush=True)
            tick, seen = time.perf_counter(), 0
        if val_loader is not None and (step % args.val_every == 0 or step == args.steps):
            started = time.perf_counter()
            losses = evaluate(model, val_loader, device, args.loss)
            print(format_losses("val", step, losses), flush=True)
            tick += time.perf_counter() - started
    if val_loader is None:
        print("val: no validation objects (raise --val-fraction)", flush=True)
    if args.save:
        store = open_dataset(args.store)
        checkpoint.save_checkpoint(
            args.save,
            model,
            args.channels,
            args.scale,
            store.manifest.config_digest,
            args.steps,
            network=network.NETS[args.net],
            depth_encoding=args.depth_encoding,
        )
    return history


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; 0 on success, 2 without torch or on bad input, 1 on a diverged run."""
    args = parse_args(argv)
    try:
        import torch  # noqa: F401
    except ImportError:
        print(TORCH_HINT, file=sys.stderr)
        return 2
    try:
        train(args)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except FloatingPointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
