"""The network's input encodings (SPEC §14): the authors' matplotlib jet as float RGB, and
OpenCV's map kept as an option; numpy and torch give the same values."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import write_small_store
from gpnet_datagen.storage.loaders.transforms import encode_depth, jet, jet_table

# matplotlib's jet, lib/matplotlib/_cm.py ``_jet_data``: per channel the knots (x, value) of
# the published segment table, written here from it (matplotlib is not a dependency)
KNOTS = {
    0: ((0.0, 0.0), (0.35, 0.0), (0.66, 1.0), (0.89, 1.0), (1.0, 0.5)),
    1: ((0.0, 0.0), (0.125, 0.0), (0.375, 1.0), (0.64, 1.0), (0.91, 0.0), (1.0, 0.0)),
    2: ((0.0, 0.5), (0.11, 1.0), (0.34, 1.0), (0.65, 0.0), (1.0, 0.0)),
}
# matplotlib.cm.jet(x)[:3] at x = 0, 0.5, 1 (its 256-entry table at entries 0, 128, 255)
PUBLISHED = {0.0: (0.0, 0.0, 0.5), 0.5: (0.49019608, 1.0, 0.47754586), 1.0: (0.5, 0.0, 0.0)}
STEEPEST = 0.5 / 0.11  # blue's first segment, value per unit of x


def test_the_gpnet_encoding_is_matplotlibs_jet_over_0_4_to_1_4_m():
    for x, rgb in PUBLISHED.items():
        image = encode_depth(np.full((2, 3), 0.4 + x))  # float64: 0.9 - 0.4 is 0.5
        assert image.shape == (3, 2, 3) and image.dtype == np.float32
        assert image.flags.c_contiguous
        np.testing.assert_allclose(image[:, 0, 0], rgb, atol=1e-7)
    # below 0.4 m (0: no return) the first colour, beyond 1.4 m the last, as matplotlib's
    # under and over colours
    ends = encode_depth(np.array([[0.0, 0.2, 1.6, 9.0]], np.float32))[:, 0]
    np.testing.assert_allclose(ends.T, [PUBLISHED[0.0]] * 2 + [PUBLISHED[1.0]] * 2, atol=1e-7)
    # at every knot of every channel the knot's value, within one of the table's 256 steps
    for channel, knots in KNOTS.items():
        for x, value in knots:
            got = encode_depth(np.array([[0.4 + x]]))[channel, 0, 0]
            assert abs(got - value) <= STEEPEST / 255 + 1e-6, (channel, x, got, value)


def test_the_opencv_encoding_is_the_old_input_and_differs_by_up_to_0_13():
    depth = np.linspace(0.3, 1.5, 400, dtype=np.float32).reshape(20, 20)
    old = jet(depth).transpose(2, 0, 1).astype(np.float32) / np.float32(255.0)
    np.testing.assert_array_equal(encode_depth(depth, "opencv"), old)
    gap = np.abs(jet_table("opencv")[:, ::-1] - jet_table("gpnet")).max()
    assert 0.12 < gap < 0.14  # the silent difference the old input had, channels swapped
    with pytest.raises(ValueError, match="depth_encoding must be one of"):
        encode_depth(depth, "viridis")


def test_torch_gives_the_same_input_in_the_dataset_and_the_loader(tmp_path):
    torch = pytest.importorskip("torch", reason="needs the optional extra gpnet-datagen[torch]")
    from gpnet_datagen.storage.loaders.torch_adapter import encoded_image, torch_loader, torch_views

    rng = np.random.default_rng(0)
    depth = rng.uniform(0.0, 1.6, (2, 30, 40)).astype(np.float32)
    depth[0, 0, :6] = [0.4, 1.4, 0.9, 0.4 + 1 / 256, 0.4 + 128 / 256, 0.0]  # table steps
    for encoding in ("gpnet", "opencv"):
        got = encoded_image(torch.from_numpy(depth), encoding).numpy()
        want = np.stack([encode_depth(d, encoding) for d in depth])
        np.testing.assert_array_equal(got, want)
    url = str(tmp_path / "s.zarr")
    write_small_store(url, (3,))
    item = torch_views(url, [1], depth_encoding="gpnet")[0]
    np.testing.assert_array_equal(item["image"].numpy(), encode_depth(item["depth"].numpy()))
    batch = next(iter(torch_loader(url, [0, 1], batch_size=2, depth_encoding="gpnet")))
    want = np.stack([encode_depth(d) for d in batch["depth"].numpy()])
    np.testing.assert_array_equal(batch["image"].numpy(), want)
    assert "image" not in torch_views(url, [1])[0]  # no encoding asked: the items as before
