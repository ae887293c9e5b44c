"""Vision and pose helpers that policy programs may import (`from evo_aor.vision import red_mask, ...`).

Small, tested building blocks, pure numpy and cv2; programs are free to do their own instead.

- Colour segmentation and depth back-projection in the top-down (OpenCV) image convention:
  `hsv_mask`, `red_mask`, `green_mask`, `largest_component`, `mask_centroid`, `backproject_mask`.
- Locating objects from one RGB-D frame: `blob_points` (the world points of the largest blob of a
  mask inside a world box, e.g. a height band above the table that leaves out the arm),
  `top_face`, `square_fit`, `box_pose` and `locate_box` (a cube's centre and yaw from its top face).
- Orientation, with quaternions in robosuite's (x, y, z, w) order: `quat_to_matrix`,
  `rotation_vector`, `yaw_matrix`, `wrap_angle`, `wrap_quarter`; for a gripper pointing straight
  down, `down_orientation(yaw)`, its inverse `gripper_yaw(quat)` and `finger_axis(yaw)`.
- Actions (OSC_POSE deltas in the world frame): `position_action` and `orientation_action`.

Only the names in `__all__` are visible to a program in the sandbox.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = [
    "ROTATION_ACTION_SCALE",
    "backproject_mask",
    "blob_points",
    "box_pose",
    "down_orientation",
    "finger_axis",
    "green_mask",
    "gripper_yaw",
    "hsv_mask",
    "largest_component",
    "locate_box",
    "mask_centroid",
    "orientation_action",
    "param_values",
    "position_action",
    "quat_to_matrix",
    "red_mask",
    "rotation_vector",
    "square_fit",
    "top_face",
    "wrap_angle",
    "wrap_quarter",
    "yaw_matrix",
]

ROTATION_ACTION_SCALE = 0.5  # rad of rotation per unit of the OSC_POSE rotation action
_DOWN = np.diag([1.0, -1.0, -1.0])  # gripper pointing down at yaw 0: fingers close along world y
_NO_LOW = (-math.inf, -math.inf, -math.inf)
_NO_HIGH = (math.inf, math.inf, math.inf)


def param_values(params: dict) -> dict:
    """{name: value} from a PARAMS dict of (value, low, high)."""
    return {name: spec[0] for name, spec in params.items()}


# ----------------------------------------------------------------------------- colour and pixels


def hsv_mask(rgb: np.ndarray, lower: tuple, upper: tuple) -> np.ndarray:
    """Boolean mask of pixels whose OpenCV HSV (H in 0-179, S and V in 0-255) lies in [lower, upper]."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return cv2.inRange(hsv, np.array(lower, np.uint8), np.array(upper, np.uint8)) > 0


def red_mask(rgb: np.ndarray, min_saturation: int = 120, min_value: int = 60) -> np.ndarray:
    """Red pixels (hue wraps around 0)."""
    low = hsv_mask(rgb, (0, min_saturation, min_value), (8, 255, 255))
    high = hsv_mask(rgb, (172, min_saturation, min_value), (179, 255, 255))
    return low | high


def green_mask(rgb: np.ndarray, min_saturation: int = 80, min_value: int = 40) -> np.ndarray:
    """Green pixels (cubeB; note that the UR5e's links are green too, higher up)."""
    return hsv_mask(rgb, (40, min_saturation, min_value), (85, 255, 255))


def largest_component(mask: np.ndarray, min_area: int = 15) -> np.ndarray | None:
    """The largest 8-connected blob of `mask`, or None when it is smaller than `min_area` pixels."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[best, cv2.CC_STAT_AREA] < min_area:
        return None
    return labels == best


def mask_centroid(mask: np.ndarray) -> tuple[float, float]:
    """(row, col) centre of a non-empty mask."""
    rows, cols = np.nonzero(mask)
    return float(rows.mean()), float(cols.mean())


def backproject_mask(camera, mask: np.ndarray, depth: np.ndarray, max_depth: float = 3.0) -> np.ndarray | None:
    """World points (N, 3) of the visible surface under `mask`, or None if none has valid depth."""
    rows, cols = np.nonzero(mask)
    z = depth[rows, cols]
    valid = (z > 0) & (z < max_depth)
    if not valid.any():
        return None
    return camera.backproject(rows[valid], cols[valid], z[valid])


# ----------------------------------------------------------------------------- locating objects


def blob_points(
    camera,
    mask: np.ndarray,
    depth: np.ndarray,
    low=None,
    high=None,
    min_points: int = 10,
    max_depth: float = 3.0,
) -> np.ndarray | None:
    """World points (N, 3) of the largest 8-connected blob among the pixels of `mask` that have valid
    depth (0 < z < `max_depth`) and whose back-projected points lie strictly inside the world box
    `low < p < high` (x, y, z triples; None, or +-inf in a coordinate, leaves it unbounded).

    The box is applied before the blobs are formed, so a height band just above the table keeps a
    cube and drops same-coloured robot links higher up. None when fewer than `min_points` pixels are
    left at any stage (in the mask, inside the box, in the largest blob)."""
    rows, cols = np.nonzero(mask)
    if len(rows) < min_points:
        return None
    z = depth[rows, cols]
    low = np.asarray(_NO_LOW if low is None else low, dtype=float)
    high = np.asarray(_NO_HIGH if high is None else high, dtype=float)
    with np.errstate(invalid="ignore"):  # points of invalid depth (inf, nan) are dropped below
        points = camera.backproject(rows, cols, z)
        keep = (z > 0) & (z < max_depth) & np.all(points > low, axis=1) & np.all(points < high, axis=1)
    if keep.sum() < min_points:
        return None
    rows, cols, points = rows[keep], cols[keep], points[keep]
    kept = np.zeros(mask.shape[:2], bool)
    kept[rows, cols] = True
    blob = largest_component(kept, min_area=min_points)
    return None if blob is None else points[blob[rows, cols]]


def top_face(points: np.ndarray, tolerance: float = 0.006, percentile: float = 90.0) -> tuple[float, np.ndarray]:
    """(top, face): the height of the top surface of an object's visible points (N, 3), as the
    `percentile` of their z (robust to a few stray high pixels), and the points within `tolerance`
    below it. Seen from above, a cube's face points are its top face; a can's, its top disc."""
    top = float(np.percentile(points[:, 2], percentile))
    return top, points[points[:, 2] > top - tolerance]


def square_fit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre_xy, yaw) of the smallest rectangle around points' x-y (cv2.minAreaRect, fitted in
    millimetres); for a square face the yaw is only defined modulo 90 degrees, so it is returned in
    [-pi/4, pi/4)."""
    (cx, cy), _, angle = cv2.minAreaRect((points[:, :2] * 1000.0).astype(np.float32))
    return np.array([cx, cy]) / 1000.0, wrap_quarter(math.radians(angle))


def box_pose(
    points: np.ndarray, half_size: float, tolerance: float = 0.006, percentile: float = 90.0, min_face: int = 8
) -> tuple[np.ndarray, float | None]:
    """(centre, yaw) of an upright cube of half-size `half_size` from its visible points (N, 3).

    The top face (see `top_face`) gives z (the face height minus the half-size) and x-y: the mean of
    the face points' median and the fitted square's centre (less biased by missing edge pixels than
    the median alone); `square_fit` gives the yaw modulo 90 degrees. The yaw is None (and x-y the
    median alone) when the face has fewer than `min_face` points."""
    top, face = top_face(points, tolerance, percentile)
    centre = np.array([float(np.median(face[:, 0])), float(np.median(face[:, 1])), top - half_size])
    if len(face) < min_face:
        return centre, None
    xy, yaw = square_fit(face)
    centre[:2] = 0.5 * centre[:2] + 0.5 * xy
    return centre, yaw


def locate_box(
    camera,
    mask: np.ndarray,
    depth: np.ndarray,
    half_size: float,
    z_low: float,
    z_high: float,
    min_points: int = 10,
) -> tuple[np.ndarray, float | None] | None:
    """(centre, yaw) of an upright cube seen under `mask` (the largest blob of mask pixels whose
    points lie in the height band z_low < z < z_high, see `blob_points`), or None if there is none.

    The centre is in world metres, the yaw in [-pi/4, pi/4) (a cube's faces repeat every 90
    degrees), or None when too little of the top face is visible; see `box_pose`."""
    points = blob_points(camera, mask, depth, (-math.inf, -math.inf, z_low), (math.inf, math.inf, z_high), min_points)
    if points is None:
        return None
    return box_pose(points, half_size)


# ----------------------------------------------------------------------------- orientation


def quat_to_matrix(q) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion in (x, y, z, w) order (robosuite's eef_quat)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_vector(R) -> np.ndarray:
    """Axis-angle vector (axis times angle in radians) of a rotation matrix, for angles below pi
    (near pi the axis is ill-conditioned); zero for the identity."""
    R = np.asarray(R, dtype=float)
    angle = math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * math.sin(angle))
    return axis * angle


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation by `yaw` radians about the world z axis."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_angle(angle: float) -> float:
    """The angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def wrap_quarter(angle: float) -> float:
    """The angle modulo 90 degrees, in [-pi/4, pi/4)."""
    return (angle + math.pi / 4) % (math.pi / 2) - math.pi / 4


def down_orientation(yaw: float) -> np.ndarray:
    """The gripper's orientation (3x3) pointing straight down, turned by `yaw` about the vertical.

    At yaw 0 it is diag(1, -1, -1): the gripper's z axis points down and its fingers close along
    world y; `finger_axis(yaw)` gives the closing direction at other yaws."""
    return yaw_matrix(yaw) @ _DOWN


def gripper_yaw(quat) -> float:
    """The yaw of a gripper orientation given as an (x, y, z, w) quaternion: the angle of its x axis
    in the world x-y plane, so `gripper_yaw` of `down_orientation(yaw)` is `yaw` (wrapped)."""
    R = quat_to_matrix(quat)
    return math.atan2(R[1, 0], R[0, 0])


def finger_axis(yaw: float) -> np.ndarray:
    """World x-y unit direction along which the fingers close for `down_orientation(yaw)`."""
    return np.array([math.sin(yaw), -math.cos(yaw)])


# ----------------------------------------------------------------------------- actions


def position_action(current, target, gain: float, limit: float = 1.0) -> np.ndarray:
    """Proportional translation action: `gain` (action per metre) times the error, each clipped to
    [-limit, limit]. With OSC_POSE, 1.0 moves the end effector about 1.2 cm per 20 Hz step."""
    return np.clip(gain * (np.asarray(target, dtype=float) - np.asarray(current, dtype=float)), -limit, limit)


def orientation_action(current_quat, target_R, gain: float, limit: float = 1.0) -> np.ndarray:
    """Proportional rotation action that turns the gripper from `current_quat` (x, y, z, w) towards
    the orientation matrix `target_R`: `gain` times the world-frame rotation vector of the error
    (target_R @ current.T) in units of the action (ROTATION_ACTION_SCALE = 0.5 rad), each clipped to
    [-limit, limit]. Gain 1.0 would close the error in one step if the arm followed exactly."""
    error = rotation_vector(target_R @ quat_to_matrix(current_quat).T)
    return np.clip(gain * error / ROTATION_ACTION_SCALE, -limit, limit)
