"""Pictures of a labelled view: jet depth, instance outlines, label pixels by q, gripper
outlines.

Images are (H, W, 3) uint8 BGR, as OpenCV writes them.
"""

from __future__ import annotations

import cv2
import numpy as np

from gpnet_datagen.render.cameras import project
from gpnet_datagen.schemas.config import GripperConfig
from gpnet_datagen.storage.loaders.transforms import jet
from gpnet_datagen.storage.reader import ViewSample
from gpnet_datagen.workers.frames import matrix_from_wxyz
from gpnet_datagen.workers.grasps.gripper import box_corners, gripper_boxes
from gpnet_datagen.workers.hands.hand_collision import sweep_hand
from gpnet_datagen.workers.hands.hand_source import local_hand

POSITIVE = (0, 200, 0)
NEGATIVE = (0, 0, 230)
OUTLINE = (255, 255, 255)
# the 12 edges of a box, as pairs of corner numbers of workers.grasps.gripper.box_corners
_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def draw_view(
    sample: ViewSample, gripper: GripperConfig | None = None, rows: np.ndarray | None = None
) -> np.ndarray:
    """The view's depth in jet, the outline of each object instance (so that objects that touch
    in a scene stay apart), every label pixel (green q = 1, red q = 0) and, for each row number
    in ``rows``, the open gripper at that row's grasp."""
    image = jet(sample.depth)
    for k in np.unique(sample.instance[sample.instance > 0]):
        outline, _ = cv2.findContours(
            (sample.instance == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
        )
        cv2.drawContours(image, outline, -1, OUTLINE, 1)
    labels = sample.labels
    for (u, v), q in zip(labels["uv"], labels["q"], strict=True):
        cv2.circle(image, (int(u), int(v)), 2, POSITIVE if q else NEGATIVE, -1)
    if gripper is not None and rows is not None:
        for r in rows:
            draw_gripper(image, sample, gripper, int(r))
    return image


def outline_boxes(gripper: GripperConfig, width: float) -> np.ndarray:
    """Boxes (B, 2, 3) min/max corners, grasp frame, that outline the gripper at a grasp of
    ``width``: the box model's three, or a robot description's hulls' bounding boxes with
    the hand opened as it approaches (SPEC §12)."""
    if gripper.hand is None:
        return gripper_boxes(gripper)
    hand = local_hand(gripper.hand)
    still = gripper.model_copy(update={"approach_distance": 0.0})
    swept = sweep_hand(hand, np.array([width]), still)
    return np.array(
        [
            [v.min(axis=0) + swept.offsets[e, 0], v.max(axis=0) + swept.offsets[e, 0]]
            for e, bodies in enumerate(swept.shapes)
            for v, _ in [bodies[swept.shape_index[e, 0]]]
        ]
    )


def gripper_outline(sample: ViewSample, gripper: GripperConfig, row: int) -> np.ndarray:
    """Pixel segments (B * 12, 2, 2) float64 of the open gripper's boxes (:func:`outline_boxes`)
    at label row ``row``.

    The grasp frame is the row's: its centre back-projected from (tcp_uv, tcp_depth), its
    orientation the stored quaternion (camera frame, w x y z).
    """
    labels = sample.labels
    k = sample.intrinsics
    (u, v), depth = labels["tcp_uv"][row].astype(np.float64), float(labels["tcp_depth"][row])
    centre = np.array([(u - k[0, 2]) / k[0, 0] * depth, (v - k[1, 2]) / k[1, 1] * depth, depth])
    R_camera_grasp = matrix_from_wxyz(labels["quaternion"][row])
    boxes = outline_boxes(gripper, float(labels["width"][row]))
    corners = box_corners(boxes) @ R_camera_grasp.T + centre  # (B, 8, 3)
    corners[..., 2] = np.maximum(corners[..., 2], 1e-3)
    pixels = project(corners.reshape(-1, 3), k).reshape(len(boxes), 8, 2)
    edges = np.array(_EDGES)
    return pixels[:, edges].reshape(-1, 2, 2)


def draw_gripper(image: np.ndarray, sample: ViewSample, gripper: GripperConfig, row: int) -> None:
    """Draw the gripper outline of label row ``row`` onto ``image`` in place."""
    colour = POSITIVE if sample.labels["q"][row] else NEGATIVE
    for a, b in gripper_outline(sample, gripper, row):
        cv2.line(
            image,
            (int(round(a[0])), int(round(a[1]))),
            (int(round(b[0])), int(round(b[1]))),
            (0, 0, 0),
            3,
            cv2.LINE_AA,
        )
        cv2.line(
            image,
            (int(round(a[0])), int(round(a[1]))),
            (int(round(b[0])), int(round(b[1]))),
            colour,
            1,
            cv2.LINE_AA,
        )


def pick_rows(sample: ViewSample, count: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``count`` row numbers of distinct grasps to draw: positives first, then others."""
    labels = sample.labels
    _, first = np.unique(labels["grasp_id"], return_index=True)
    positives = first[labels["q"][first] == 1]
    negatives = first[labels["q"][first] == 0]
    take_pos = min(len(positives), max(count - 1, 0) if len(negatives) else count)
    chosen = list(rng.choice(positives, size=take_pos, replace=False)) if take_pos else []
    rest = min(len(negatives), count - len(chosen))
    if rest:
        chosen += list(rng.choice(negatives, size=rest, replace=False))
    return np.array(sorted(int(c) for c in chosen), dtype=np.int64)


def object_crop(image: np.ndarray, mask: np.ndarray, pad: int, aspect: float) -> np.ndarray:
    """The part of ``image`` around the mask (plus ``pad`` pixels), widened to ``aspect`` w/h.

    The whole image when the mask is empty.
    """
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    if len(ys) == 0:
        return image
    top, bottom = max(int(ys.min()) - pad, 0), min(int(ys.max()) + pad + 1, h)
    left, right = max(int(xs.min()) - pad, 0), min(int(xs.max()) + pad + 1, w)
    height, width = bottom - top, right - left
    if width < aspect * height:
        grow = int(aspect * height) - width
        left, right = max(left - grow // 2, 0), min(right + grow - grow // 2, w)
    else:
        grow = int(width / aspect) - height
        top, bottom = max(top - grow // 2, 0), min(bottom + grow - grow // 2, h)
    return image[top:bottom, left:right]
