"""examples/train.py, the reference training loop: it runs, learns and explains itself."""

from __future__ import annotations

import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import small_config, write_small_store
from gpnet_datagen import dense_targets, open_dataset

torch = pytest.importorskip("torch", reason="needs the optional extra gpnet-datagen[torch]")

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train.py"


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """Two catalogue objects, 6 views each: one object trains, the other validates."""
    url = str(tmp_path_factory.mktemp("train") / "small.zarr")
    write_small_store(url, (1, 3))
    return url


@pytest.fixture(scope="module")
def store_from_above(tmp_path_factory) -> str:
    """The same objects seen from within 15 degrees of straight down, where every table
    pixel lies farther than the object's top. The network's input keeps absolute depth
    (GP-net's fixed 0.4-1.4 m colour scale): fitted to one oblique view, it learns the depth
    of the positives and scores the row of table at that depth above the object. What many
    views teach is measured by benchmarks/downstream.py."""
    url = str(tmp_path_factory.mktemp("train") / "above.zarr")
    config = small_config()
    cameras = config.cameras.model_copy(update={"polar_max_deg": 15.0})
    write_small_store(url, (1, 3), config=config.model_copy(update={"cameras": cameras}))
    return url


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("train_example", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_script(*args: str, prefix: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *prefix, str(SCRIPT), *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_script_trains_with_worker_processes(store):
    flags = ["--steps", "6", "--batch-size", "2", "--workers", "2", "--log-every", "2"]
    flags += ["--val-every", "3", "--val-fraction", "0.5", "--test-fraction", "0"]
    done = run_script(store, "--scale", "0.25", *flags)
    assert done.returncode == 0, done.stderr
    train = re.findall(r"^train step=(\d+) loss=(\S+) .*views/s=(\S+)$", done.stdout, re.M)
    val = re.findall(r"^val step=(\d+) loss=(\S+)", done.stdout, re.M)
    assert [int(step) for step, _, _ in train] == [2, 4, 6]
    assert [int(step) for step, _ in val] == [3, 6]
    losses = [float(loss) for _, loss, _ in train] + [float(loss) for _, loss in val]
    assert all(math.isfinite(loss) and loss > 0 for loss in losses), done.stdout
    assert all(float(rate) > 0 for _, _, rate in train)
    assert "views: train 6 val 6" in done.stdout


def test_loss_falls_on_one_repeated_batch(store, example):
    args = example.parse_args([store, "--scale", "0.25", "--batch-size", "2", "--workers", "0"])
    torch.manual_seed(0)
    split = example.split_views(store, 0, 0.5, 0.0)
    batch = next(iter(example.make_loader(store, split["train"], args, shuffle=False)))
    assert batch["image"].shape == (2, 3, 120, 160)
    assert batch["quaternion"].shape == (2, 120, 160, 4)
    assert (batch["has_label"] & (batch["q"] == 1)).any()  # positives survive the downscale
    model = example.build_model(8)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = [example.train_step(model, optimiser, batch) for _ in range(40)]
    first, last = history[0], history[-1]
    assert all(math.isfinite(h["loss"]) for h in history)
    assert last["loss"] < 0.7 * first["loss"], (first, last)
    assert last["rotation"] < first["rotation"], (first, last)


def test_a_batch_without_positives_has_finite_zero_pose_losses(example):
    shape = (2, 8, 8)
    batch = {
        "has_label": torch.ones(shape, dtype=torch.bool),
        "q": torch.zeros(shape),
        "quaternion": torch.zeros(*shape, 4),
        "width": torch.zeros(shape),
    }
    model = example.build_model(4)
    losses = example.gpnet_loss(example.predict(model, torch.rand(2, 3, 8, 8)), batch)
    losses["loss"].backward()
    values = {name: float(value.detach()) for name, value in losses.items()}
    assert values["rotation"] == 0 and values["width"] == 0
    assert math.isfinite(values["loss"]) and values["q"] > 0
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_downscaled_labels_land_on_their_pixels(store, example):
    sample = open_dataset(store)[0]
    small = example.downscale(sample, 0.25)
    maps = dense_targets(small)
    assert small.depth.shape == small.mask.shape == (120, 160)
    u, v = small.labels["uv"].T
    positive = small.labels["q"] == 1
    assert maps["has_label"][v, u].all()
    assert (maps["q"][v[positive], u[positive]] == 1).all()
    np.testing.assert_allclose(small.intrinsics[0, 0], sample.intrinsics[0, 0] / 4)


def test_a_saved_checkpoint_proposes_grasps_on_the_object(store_from_above, example, tmp_path):
    """A checkpoint of examples/train.py holds the network, its input and the store's config
    digest, and loads in datagen evaluate's model policy, which maps a full-size depth image
    to full-size maps that are the network's own outputs at the training scale (each 4 x 4
    block one of them): a network fitted to one view scores that view's object above the rest
    through the checkpoint too, and every grasp the post-processing proposes lies on the
    object's mask. The script's --save writes one; a bare state_dict and a damaged file are
    refused with their reason."""
    from gpnet_datagen.datagen.trials.checkpoint import (
        CheckpointError,
        checkpoint_model,
        read_checkpoint,
        save_checkpoint,
    )
    from gpnet_datagen.workers.grasps.proposals import select_proposals

    store = store_from_above
    # the OpenCV input this fit was tuned on (the authors' input, the default, is checked
    # through a checkpoint by test_the_authors_network_trains_saves_and_is_evaluated)
    flags = ["--scale", "0.25", "--batch-size", "1", "--workers", "0"]
    args = example.parse_args([store, *flags, "--depth-encoding", "opencv"])
    torch.manual_seed(0)
    view = int(example.split_views(store, 0, 0.0, 0.0)["train"][0])
    batch = next(iter(example.make_loader(store, np.array([view]), args, shuffle=False)))
    network = example.build_model(8)
    optimiser = torch.optim.Adam(network.parameters(), lr=3e-3)
    for _ in range(240):
        example.train_step(network, optimiser, batch)
    path = tmp_path / "net.pt"
    digest = open_dataset(store).manifest.config_digest
    save_checkpoint(path, network, 8, 0.25, digest, 240, depth_encoding="opencv")
    data = path.read_bytes()
    content = read_checkpoint(data)
    assert content["config_digest"] == digest and content["scale"] == 0.25
    model = checkpoint_model(data)
    sample = open_dataset(store)[view]
    q, quaternion, width = model(sample.depth, sample.intrinsics)
    assert q.shape == sample.depth.shape and quaternion.shape == (*q.shape, 4)
    assert 0 <= q.min() and q.max() <= 1
    np.testing.assert_allclose(np.linalg.norm(quaternion, axis=-1), 1.0, atol=1e-4)
    network.eval()
    with torch.no_grad():
        direct = example.predict(network, batch["image"])
    np.testing.assert_allclose(q[::4, ::4], torch.sigmoid(direct["q_logit"][0]).numpy(), atol=1e-5)
    np.testing.assert_allclose(quaternion[::4, ::4], direct["quaternion"][0].numpy(), atol=1e-5)
    assert q[sample.mask].mean() > q[~sample.mask].mean() + 0.2
    best = select_proposals(q, quaternion, width, 4, 0.4, 10)
    assert 1 <= len(best) <= 10 and np.all(best.q > 0.4)
    u, v = best.uv.T
    off = np.count_nonzero(~sample.mask[v, u])
    assert off == 0, f"{off} of {len(best)} proposals off the object"
    # the script's own --save
    saved = tmp_path / "script.pt"
    flags = ["--steps", "2", "--batch-size", "2", "--workers", "0", "--val-fraction", "0"]
    done = run_script(store, *flags, "--test-fraction", "0", "--save", str(saved))
    assert done.returncode == 0, done.stderr
    assert read_checkpoint(saved.read_bytes())["steps"] == 2
    bare = tmp_path / "bare.pt"
    torch.save(network.state_dict(), bare)
    with pytest.raises(CheckpointError, match="not a gpnet-datagen checkpoint"):
        read_checkpoint(bare.read_bytes())
    with pytest.raises(CheckpointError, match="does not load"):
        read_checkpoint(data[: len(data) // 2])


def test_the_authors_network_trains_saves_and_is_evaluated(store, example, tmp_path):
    """--net fcn-resnet50: torchvision's fcn_resnet50 layout with the authors' six outputs
    (ResNet-50 without its classifier 23,508,032 parameters, the FCN head 9,441,286: 2048 x
    512 x 9, 1,024 of batch norm, 512 x 6 + 6), with their loss by default; a few steps on
    the CPU, saved in our checkpoint format, and one trial of datagen evaluate --policy model."""
    from gpnet_datagen.datagen.cli import main
    from gpnet_datagen.datagen.trials.checkpoint import read_checkpoint

    net = example.build_network("fcn-resnet50")
    assert sum(p.numel() for p in net.parameters()) == 23_508_032 + 9_441_286
    keys = net.state_dict()
    assert keys["backbone.layer4.2.conv3.weight"].shape == (2048, 512, 1, 1)
    assert keys["classifier.4.weight"].shape == (6, 512, 1, 1)
    args = example.parse_args([store, "--net", "fcn-resnet50"])
    assert args.loss == "gpnet" and args.depth_encoding == "gpnet"
    saved = tmp_path / "fcn.pt"
    flags = ["--steps", "2", "--batch-size", "1", "--workers", "0", "--scale", "0.125"]
    flags += ["--val-fraction", "0", "--test-fraction", "0", "--net", "fcn-resnet50"]
    done = run_script(store, *flags, "--save", str(saved))
    assert done.returncode == 0, done.stderr
    losses = [float(x) for x in re.findall(r"^train step=\d+ loss=(\S+)", done.stdout, re.M)]
    assert losses and all(math.isfinite(x) and x > 0 for x in losses)
    content = read_checkpoint(saved.read_bytes())
    assert content["network"] == "fcn-resnet50" and content["input"]["encoding"] == "gpnet"
    # the checkpoint's model is the saved network fed the authors' input: its maps at the
    # training scale are the network's own on the encoded, downscaled depth
    from gpnet_datagen.datagen.trials.checkpoint import checkpoint_model
    from gpnet_datagen.storage.loaders.transforms import encode_depth

    sample = open_dataset(store)[0]
    q, _, _ = checkpoint_model(saved.read_bytes())(sample.depth, sample.intrinsics)
    small = example.downscale(sample, 0.125).depth
    net.load_state_dict(content["state_dict"])
    with torch.no_grad():
        direct = example.predict(net.eval(), torch.from_numpy(encode_depth(small))[None])
    np.testing.assert_allclose(q[::8, ::8], torch.sigmoid(direct["q_logit"][0]).numpy(), atol=1e-5)
    report = tmp_path / "trials.json"
    code = main(
        ["evaluate", "--policy", "model", "--checkpoint", str(saved), "--max-objects", "1",
         "--trials", "1", "--quiet", "--json", str(report)]
    )  # fmt: skip
    assert code == 0 and report.exists()


def test_the_authors_plain_loss_is_the_mean_over_labelled_pixels(example):
    """--loss gpnet: the cross-entropy's plain mean over every pixel with a label (the
    authors' _qual_loss_fn), not the class-balanced mean: one positive among three negatives,
    all predicted at logit 0, costs log 2 either way; predicted right with logit 4 on the
    negatives only, the plain mean weighs the wrong positive 1 / 4, the balanced 1 / 2."""
    has_label = torch.ones(1, 1, 4, dtype=torch.bool)
    q = torch.tensor([[[1.0, 0.0, 0.0, 0.0]]])
    logit = torch.tensor([[[0.0, -4.0, -4.0, -4.0]]])
    plain = example.quality_loss(logit, q, has_label, balanced=False)
    balanced = example.quality_loss(logit, q, has_label)
    wrong, right = math.log(2.0), math.log1p(math.exp(-4.0))
    assert float(plain) == pytest.approx((wrong + 3 * right) / 4)
    assert float(balanced) == pytest.approx((wrong + right) / 2)
