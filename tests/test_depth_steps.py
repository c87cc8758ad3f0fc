"""The store's depth steps (``storage.encoded_views.encode_depth``): metres to 0.1 mm steps,
the same steps whether or not the caller gives the largest depth."""

import numpy as np

from gpnet_datagen.storage.encoded_views import encode_depth
from gpnet_datagen.storage.layout import DEPTH_MAX, DEPTH_UNIT


def test_steps_round_half_up_and_drop_what_lies_past_the_range():
    depth = np.array([[0.0, 0.00005, 0.00015, 1.0, DEPTH_MAX, 6.56, 100.0]], np.float32)
    steps = encode_depth(depth)
    assert steps.dtype == np.uint16
    # 0.5 and 1.5 steps (as float32 makes them) round up; past 6.5535 m: 0, no return
    assert steps.tolist() == [[0, 1, 2, 10000, 65535, 0, 0]]


def test_the_largest_depth_given_spares_a_pass_not_a_step():
    rng = np.random.default_rng(0)
    near = rng.uniform(0.0, 6.5, (48, 64)).astype(np.float32)
    far = near.copy()
    far[3, 5] = 7.0  # one return past the range: masked
    edge = np.full((4, 4), np.float32(DEPTH_MAX))  # the last step itself: kept
    for depth in (near, far, edge, np.zeros((2, 3), np.float32), np.zeros((0, 4), np.float32)):
        most = float(depth.max()) if depth.size else -np.inf
        np.testing.assert_array_equal(encode_depth(depth, most), encode_depth(depth))
    assert encode_depth(far, float(far.max()))[3, 5] == 0
    assert encode_depth(edge, float(edge.max())).max() == round(DEPTH_MAX / DEPTH_UNIT)
