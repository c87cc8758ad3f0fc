"""The network's input transforms (SPEC §8, §14): the jet colour maps and the Kinect noise
model."""

from __future__ import annotations

import numpy as np

FOCAL = 480.0  # px, the Kinect model's focal length
BASELINE = 0.075  # m
INVALID = 99999999.9  # disparity of a pixel without a measurement
WINDOW = 9
INLIER_DISTANCE = 0.1


def jet(depth: np.ndarray, near: float = 0.4, far: float = 1.4) -> np.ndarray:
    """(H, W, 3) uint8 input image: depth clipped to [near, far] m, scaled to 0..255 and
    coloured with OpenCV's jet map (channels in OpenCV's BGR order)."""
    import cv2

    scaled = (np.clip(depth, near, far) - near) * (255.0 / (far - near))
    return cv2.applyColorMap(np.round(scaled).astype(np.uint8), cv2.COLORMAP_JET)


# matplotlib's jet (lib/matplotlib/_cm.py, ``_jet_data``): per channel the knots (x, y) of a
# piecewise-linear map of [0, 1]; matplotlib samples it at 256 points (i / 255) into its table
JET_KNOTS = {
    "red": ((0.0, 0.0), (0.35, 0.0), (0.66, 1.0), (0.89, 1.0), (1.0, 0.5)),
    "green": ((0.0, 0.0), (0.125, 0.0), (0.375, 1.0), (0.64, 1.0), (0.91, 0.0), (1.0, 0.0)),
    "blue": ((0.0, 0.5), (0.11, 1.0), (0.34, 1.0), (0.65, 0.0), (1.0, 0.0)),
}
DEPTH_ENCODINGS = ("gpnet", "opencv")
LUT_SIZE = 256


def jet_table(encoding: str = "gpnet") -> np.ndarray:
    """(256, 3) float32 colours of a depth encoding's table, channels in its order: ``gpnet``
    matplotlib's jet in RGB (the authors' ``depth_encoding``); ``opencv`` OpenCV's
    COLORMAP_JET in BGR, / 255."""
    check_encoding(encoding)
    if encoding == "opencv":
        import cv2

        levels = np.arange(LUT_SIZE, dtype=np.uint8)[:, None]
        return (cv2.applyColorMap(levels, cv2.COLORMAP_JET)[:, 0] / 255.0).astype(np.float32)
    x = np.linspace(0.0, 1.0, LUT_SIZE)
    channels = [np.interp(x, *np.array(JET_KNOTS[c]).T) for c in ("red", "green", "blue")]
    return np.stack(channels, axis=1).astype(np.float32)


def jet_index(depth: np.ndarray, encoding: str, near: float, far: float) -> np.ndarray:
    """(…) int64 table entries of depths (…) metres: ``gpnet`` as matplotlib indexes its
    table, ``floor(256 (d - near) / (far - near))`` clipped to [0, 255] (below ``near``,
    0 m included: the first colour; beyond ``far``: the last), rounded to the depth's float
    type after each step as matplotlib rounds it; ``opencv`` as :func:`jet`,
    the depth clipped to [near, far] and scaled to 0..255, rounded."""
    check_encoding(encoding)
    if encoding == "opencv":
        scaled = (np.clip(depth, near, far) - near) * (255.0 / (far - near))
        return np.round(scaled).astype(np.int64)
    depth = np.asarray(depth)
    # matplotlib's arithmetic (Normalize, then Colormap): each step in float64, its result
    # kept in the image's float type (float32 stays float32), so that a depth on the edge
    # of two table entries gets the entry matplotlib gives it
    kept = depth.dtype if depth.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    shifted = (depth.astype(np.float64) - near).astype(kept)
    norm = (shifted.astype(np.float64) / (far - near)).astype(kept)
    return np.clip(np.floor(norm * LUT_SIZE), 0, LUT_SIZE - 1).astype(np.int64)


def encode_depth(
    depth: np.ndarray, encoding: str = "gpnet", near: float = 0.4, far: float = 1.4
) -> np.ndarray:
    """The network's input (3, H, W) float32 in [0, 1] of a depth image (H, W) metres.

    ``gpnet`` (the default, SPEC §14): the authors' ``depth_encoding`` (AuCoRoboticsMU/GP-net
    src/utils.py), matplotlib's jet over [near, far] as RGB, without matplotlib;
    ``opencv``: :func:`jet`'s OpenCV map, BGR, / 255 (this package's earlier input). The
    two differ by up to 0.13 a channel, so a network is fed the encoding it was trained on."""
    return np.take(jet_table(encoding).T, jet_index(depth, encoding, near, far), axis=1)


def check_encoding(encoding: str) -> str:
    """``encoding`` if it is one of :data:`DEPTH_ENCODINGS`, else ``ValueError`` naming them."""
    if encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth_encoding must be one of {DEPTH_ENCODINGS}, got {encoding!r}")
    return encoding


def dot_grid(height: int, width: int, spacing: int = 3) -> np.ndarray:
    """The default dot pattern (H, W) uint8: a dot (255) every ``spacing`` pixels.

    The authors' Kinect pattern image is not public; this regular grid stands in for it.
    """
    pattern = np.zeros((height, width), np.uint8)
    pattern[::spacing, ::spacing] = 255
    return pattern


def kinect_noise(
    depth: np.ndarray, rng: np.random.Generator, dot_pattern: np.ndarray | None = None
) -> np.ndarray:
    """Depth (H, W) float32 metres through the Handa et al. (2014) Kinect model, seeded.

    Pixel shifts ~ N(0, 0.5 px) by remapping; disparity 480 x 0.075 / depth quantised to
    1/8 px; the 9 x 9 dot-pattern filter (``dot_pattern`` (>= H, >= W) uint8, default
    :func:`dot_grid`); then ``35130 / round(35130 / round(100 d) + N(0, 1) / 6 + 0.5) / 100``.
    Pixels without a measurement come out 0.
    """
    import cv2

    h, w = depth.shape
    shifts = rng.normal(0.0, 0.5, (2, h, w)).astype(np.float32)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    map_x = np.clip(xs + shifts[0], 0, w - 1)
    map_y = np.clip(ys + shifts[1], 0, h - 1)
    shifted = cv2.remap(depth.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR)
    with np.errstate(divide="ignore"):
        disparity = np.where(shifted > 0, FOCAL * BASELINE / shifted, INVALID)
    disparity = np.where(disparity < INVALID, np.round(disparity * 8.0) / 8.0, INVALID)
    pattern = dot_grid(h, w) if dot_pattern is None else dot_pattern[:h, :w]
    filtered = filter_disparity(disparity, pattern.astype(np.float64))
    with np.errstate(divide="ignore"):
        clean = np.where(filtered < INVALID, FOCAL * BASELINE / filtered, 0.0)
    noise = rng.normal(size=(h, w)) / 6.0
    cm = np.round(clean * 100.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        noisy = 35130.0 / np.round(35130.0 / cm + noise + 0.5) / 100.0
    return np.where(cm > 0, noisy, 0.0).astype(np.float32)


def filter_disparity(disparity: np.ndarray, pattern: np.ndarray) -> np.ndarray:
    """The simkinect dot-pattern filter, vectorised over the image (81 window offsets).

    At each dot whose 9 x 9 window holds enough valid, mutually consistent dots, the
    quantised disparity is kept and spread to pixels within 3 px, the nearest dot winning
    (ties to the dot earlier in raster order, as the per-pixel original does).
    """
    h, w = disparity.shape
    c = WINDOW // 2
    valid = disparity < INVALID
    pad = lambda a, value: np.pad(a, c, constant_values=value)  # noqa: E731
    d, v, p = pad(disparity, INVALID), pad(valid, False), pad(pattern, 0.0)
    offsets = [(dy, dx) for dy in range(-c, c + 1) for dx in range(-c, c + 1)]

    def shifted(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
        return a[c + dy : c + dy + h, c + dx : c + dx + w]

    dots = sum(shifted(p, dy, dx) for dy, dx in offsets) / 255.0
    valid_dots = sum(shifted(p * v, dy, dx) for dy, dx in offsets) / 255.0
    count = sum(shifted(v.astype(np.float64), dy, dx) for dy, dx in offsets)
    total = sum(shifted(np.where(v, d, 0.0), dy, dx) for dy, dx in offsets)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    consistent = np.zeros((h, w))
    for dy, dx in offsets:
        r2 = dy * dy + dx * dx
        weight = 1.0 / (r2 * 1.44) if r2 else 1.0
        near = np.abs(shifted(d, dy, dx) - mean) * weight < INLIER_DISTANCE
        consistent += shifted(p, dy, dx) * (shifted(v, dy, dx) & near) / 255.0
    rows, cols = np.mgrid[0:h, 0:w]
    inside = (rows >= c) & (cols >= c) & (rows < h - c) & (cols < w - c)
    centre = inside & (pattern > 0) & valid
    centre &= (valid_dots > dots / 1.2) & (consistent > dots / 1.2)
    value = np.where(centre, np.round(disparity * 8.0) / 8.0, INVALID)
    out = np.full((h, w), INVALID)
    best = np.zeros((h, w))
    fill = [(dy, dx) for dy, dx in offsets if dy * dy + dx * dx <= 9]
    # nearest first; among equals the larger raster offset, i.e. the earlier dot, first
    fill.sort(key=lambda o: (-1.0 / (1 + o[0] ** 2 + o[1] ** 2), -(o[0] * WINDOW + o[1])))
    for dy, dx in fill:
        weight = 1.0 / (1 + dy * dy + dx * dx)
        source = np.full((h, w), False)
        moved = np.full((h, w), INVALID)
        # pixel q takes the value of the dot at q - (dy, dx)
        ys, yd = slice(max(0, -dy), h - max(0, dy)), slice(max(0, dy), h - max(0, -dy))
        xs, xd = slice(max(0, -dx), w - max(0, dx)), slice(max(0, dx), w - max(0, -dx))
        source[yd, xd] = centre[ys, xs]
        moved[yd, xd] = value[ys, xs]
        take = source & (best < weight)
        out[take], best[take] = moved[take], weight
    return out
