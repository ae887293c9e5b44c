"""evo_aor.vision: the helpers policy programs import.

Rotations are checked against known matrices and against MuJoCo's and OpenCV's own conversions; the
locator against a synthetic pinhole scene with exact geometry and against real rendered Stack and
Lift frames, compared with the simulator's truth (only tests read it; programs never do).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from evo_aor import vision
from evo_aor.sandbox.restricted import SafeImporter
from evo_aor.sim.camera import Camera
from evo_aor.sim.episode import simulation_for
from evo_aor.sim.tasks import get_task
from evo_aor.vision import (
    ROTATION_ACTION_SCALE,
    blob_points,
    box_pose,
    down_orientation,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    locate_box,
    orientation_action,
    position_action,
    quat_to_matrix,
    red_mask,
    rotation_vector,
    square_fit,
    top_face,
    wrap_angle,
    wrap_quarter,
    yaw_matrix,
)

RNG_SEED = 7
S = math.sqrt(0.5)


def random_quats(n: int) -> np.ndarray:
    """Unit quaternions (x, y, z, w), uniformly distributed."""
    q = np.random.default_rng(RNG_SEED).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def mujoco_matrix(q_xyzw) -> np.ndarray:
    import mujoco  # after evo_aor, which picks MuJoCo's headless GL backend

    x, y, z, w = q_xyzw
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.array([w, x, y, z], dtype=float))
    return out.reshape(3, 3)


def matrix_to_quat(R) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix, by MuJoCo."""
    import mujoco

    wxyz = np.zeros(4)
    mujoco.mju_mat2Quat(wxyz, np.asarray(R, dtype=float).reshape(-1))
    return np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])


def rodrigues(rotvec) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rotvec, dtype=float).reshape(3, 1))
    return R


# ------------------------------------------------------------------------------ the sandbox's view


def test_every_public_helper_reaches_a_program_in_the_sandbox():
    module = SafeImporter().module("evo_aor.vision")
    for name in vision.__all__:
        assert not name.startswith("_")
        assert getattr(module, name) is getattr(vision, name), f"{name} is hidden from programs"
    with pytest.raises(AttributeError):
        module.cv2  # noqa: B018  (the vision module's own imports stay out of reach)


# ------------------------------------------------------------------------------ rotations


@pytest.mark.parametrize(
    ("quat", "matrix"),
    [
        ((0.0, 0.0, 0.0, 1.0), np.eye(3)),
        ((0.0, 0.0, S, S), [[0, -1, 0], [1, 0, 0], [0, 0, 1]]),  # +90 deg about z
        ((S, 0.0, 0.0, S), [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),  # +90 deg about x
        ((1.0, 0.0, 0.0, 0.0), np.diag([1.0, -1.0, -1.0])),  # 180 deg about x: pointing down
        ((0.5, 0.5, 0.5, 0.5), [[0, 0, 1], [1, 0, 0], [0, 1, 0]]),  # 120 deg about (1,1,1): x->y->z->x
    ],
)
def test_quat_to_matrix_known_rotations(quat, matrix):
    assert np.allclose(quat_to_matrix(quat), matrix, atol=1e-12)


def test_quat_to_matrix_matches_mujoco_and_is_a_rotation():
    for q in random_quats(50):
        R = quat_to_matrix(q)
        assert np.allclose(R, mujoco_matrix(q), atol=1e-12)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(quat_to_matrix(-q), R)  # q and -q are the same rotation


def test_rotation_vector_known_and_against_opencv():
    assert np.array_equal(rotation_vector(np.eye(3)), np.zeros(3))
    assert np.allclose(rotation_vector([[0, -1, 0], [1, 0, 0], [0, 0, 1]]), [0, 0, math.pi / 2])
    assert np.allclose(rotation_vector([[1, 0, 0], [0, 0, -1], [0, 1, 0]]), [math.pi / 2, 0, 0])
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(50):
        axis = rng.normal(size=3)
        vector = axis / np.linalg.norm(axis) * rng.uniform(1e-3, 3.0)  # angles below pi
        R = rodrigues(vector)
        assert np.allclose(rotation_vector(R), vector, atol=1e-9)
        assert np.allclose(rotation_vector(R), cv2.Rodrigues(R)[0].ravel(), atol=1e-9)
    for q in random_quats(50):  # round trip through the quaternion
        vector = rotation_vector(quat_to_matrix(q))
        assert np.allclose(rodrigues(vector), quat_to_matrix(q), atol=1e-8)


def test_yaw_matrix():
    assert np.allclose(yaw_matrix(math.pi / 2), [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    for a, b in [(0.3, 0.4), (-2.0, 1.1), (3.0, 3.0)]:
        assert np.allclose(yaw_matrix(a) @ yaw_matrix(b), yaw_matrix(a + b))
        assert np.allclose(yaw_matrix(a), quat_to_matrix((0.0, 0.0, math.sin(a / 2), math.cos(a / 2))))
        assert np.allclose(rotation_vector(yaw_matrix(a)), [0, 0, wrap_angle(a)])


def test_wrap_angle_and_quarter():
    for angle in np.linspace(-10.0, 10.0, 101):
        wrapped, quarter = wrap_angle(angle), wrap_quarter(angle)
        assert -math.pi <= wrapped < math.pi
        assert math.isclose(math.cos(wrapped), math.cos(angle), abs_tol=1e-12)
        assert math.isclose(math.sin(wrapped), math.sin(angle), abs_tol=1e-12)
        assert -math.pi / 4 <= quarter < math.pi / 4
        turns = (angle - quarter) / (math.pi / 2)
        assert math.isclose(turns, round(turns), abs_tol=1e-9)
    assert math.isclose(wrap_quarter(math.radians(100)), math.radians(10))
    assert math.isclose(wrap_quarter(math.radians(-50)), math.radians(40))


def test_down_orientation_points_down_and_gripper_yaw_inverts_it():
    assert np.array_equal(down_orientation(0.0), np.diag([1.0, -1.0, -1.0]))
    for yaw in np.linspace(-3.0, 3.0, 13):
        R = down_orientation(yaw)
        assert np.allclose(R[:, 2], [0, 0, -1])  # the gripper's approach axis points down
        # Rz(yaw) Rx(pi) is the quaternion (cos(yaw/2), sin(yaw/2), 0, 0).
        quat = (math.cos(yaw / 2), math.sin(yaw / 2), 0.0, 0.0)
        assert np.allclose(quat_to_matrix(quat), R, atol=1e-12)
        assert math.isclose(gripper_yaw(quat), yaw, abs_tol=1e-12)
        assert math.isclose(gripper_yaw(matrix_to_quat(R)), yaw, abs_tol=1e-9)
        assert np.allclose(finger_axis(yaw), R[:2, 1])  # fingers close along the gripper's y axis
        assert math.isclose(float(np.linalg.norm(finger_axis(yaw))), 1.0)
    assert np.allclose(finger_axis(0.0), [0, -1])  # at yaw 0 the fingers lie along world y


# ------------------------------------------------------------------------------ actions


def test_position_action_is_proportional_and_clipped():
    assert np.allclose(position_action([0, 0, 1], [0.01, -0.02, 1.0], gain=10.0), [0.1, -0.2, 0.0])
    assert np.allclose(position_action(np.zeros(3), [1.0, -1.0, 0.01], gain=10.0, limit=0.3), [0.3, -0.3, 0.1])


def test_orientation_action_small_error_and_limits():
    current = matrix_to_quat(down_orientation(0.0))
    assert np.allclose(orientation_action(current, down_orientation(0.0), gain=0.6), 0.0, atol=1e-6)
    # A 0.1 rad yaw error: a turn about world +z, gain x error / 0.5 rad per unit action.
    action = orientation_action(current, down_orientation(0.1), gain=0.6)
    assert np.allclose(action, [0.0, 0.0, 0.6 * 0.1 / ROTATION_ACTION_SCALE], atol=1e-9)
    assert np.allclose(orientation_action(current, down_orientation(-0.1), gain=0.6), -action, atol=1e-9)
    big = orientation_action(current, down_orientation(1.5), gain=2.0, limit=0.5)
    assert np.allclose(big, [0.0, 0.0, 0.5])


def test_orientation_action_closes_the_loop_in_the_world_frame():
    """Applying each action as a world-frame axis-angle turn (1.0 = 0.5 rad, as OSC_POSE does) from a
    tilted, turned pose brings the gripper to the target orientation."""
    R = rodrigues([0.4, -0.3, 0.0]) @ down_orientation(0.2)
    target = down_orientation(-0.9)
    for _ in range(60):
        action = orientation_action(matrix_to_quat(R), target, gain=0.6)
        R = rodrigues(action * ROTATION_ACTION_SCALE) @ R
    assert np.linalg.norm(rotation_vector(target @ R.T)) < 1e-4
    assert math.isclose(gripper_yaw(matrix_to_quat(R)), -0.9, abs_tol=1e-4)


# ------------------------------------------------------------------------------ synthetic scene

TABLE_TOP = 0.80
CAMERA_HEIGHT = 2.0


def top_down_camera(size: int = 256, focal: float = 600.0) -> Camera:
    """A camera at (0, 0, CAMERA_HEIGHT) looking straight down, image x along world x."""
    K = np.array([[focal, 0.0, size / 2], [0.0, focal, size / 2], [0.0, 0.0, 1.0]])
    T = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, CAMERA_HEIGHT], [0, 0, 0, 1.0]])
    return Camera("synthetic", K, T, size, size)


def pixel_grid(camera: Camera, height: float) -> np.ndarray:
    """World x-y (H, W, 2) where every pixel's ray meets the plane z = height."""
    rows, cols = np.mgrid[0 : camera.height, 0 : camera.width]
    depth = np.full(rows.size, CAMERA_HEIGHT - height)
    return camera.backproject(rows.ravel(), cols.ravel(), depth)[:, :2].reshape(camera.height, camera.width, 2)


def in_square(xy: np.ndarray, centre, yaw: float, half: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    d = xy - np.asarray(centre[:2])
    u, v = c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]
    return (np.abs(u) <= half) & (np.abs(v) <= half)


def synthetic_scene():
    """Depth and a same-coloured mask of: a cube's top face (the target), a bigger patch high up
    (a robot link), a small patch on the table (a marker), seen from straight above."""
    camera = top_down_camera()
    depth = np.full((camera.height, camera.width), CAMERA_HEIGHT - TABLE_TOP, np.float32)
    mask = np.zeros(depth.shape, bool)
    cube_centre, cube_yaw, half = np.array([0.03, -0.02, TABLE_TOP + 0.02]), math.radians(20.0), 0.02
    layers = [
        (cube_centre[2] + half, cube_centre, cube_yaw, half),  # cube top face
        (TABLE_TOP + 0.30, (-0.04, 0.06), 0.3, 0.035),  # link: larger, high above the band
        (TABLE_TOP + 0.001, (0.06, 0.06), 0.0, 0.006),  # marker: small, in the band
    ]
    for height, centre, yaw, size in layers:
        inside = in_square(pixel_grid(camera, height), centre, yaw, size)
        depth[inside] = CAMERA_HEIGHT - height
        mask |= inside
    return camera, mask, depth, cube_centre, cube_yaw, half


def test_blob_points_keeps_the_largest_blob_inside_the_box():
    camera, mask, depth, centre, _, half = synthetic_scene()
    everything = blob_points(camera, mask, depth)
    assert everything is not None and np.allclose(everything[:, 2], TABLE_TOP + 0.30, atol=1e-6)  # the link
    band = blob_points(camera, mask, depth, low=(-np.inf, -np.inf, TABLE_TOP - 0.01), high=(np.inf, np.inf, 0.9))
    assert band is not None and np.allclose(band[:, 2], centre[2] + half, atol=1e-6)  # the cube, not the marker
    assert np.all(np.abs(band[:, :2] - centre[:2]) < half * math.sqrt(2) + 0.002)
    # A world box can cut in x-y too: only the marker lies at y > 0.05 in the band.
    marker = blob_points(camera, mask, depth, low=(-np.inf, 0.05, TABLE_TOP - 0.01), high=(np.inf, np.inf, 0.9))
    assert marker is not None and np.allclose(marker[:, :2].mean(axis=0), [0.06, 0.06], atol=0.002)
    # Nothing (or too little) under the mask, or invalid depth: None.
    assert blob_points(camera, np.zeros_like(mask), depth) is None
    assert blob_points(camera, mask, depth, min_points=10**6) is None
    assert blob_points(camera, mask, np.zeros_like(depth)) is None
    assert blob_points(camera, mask, np.full_like(depth, np.inf)) is None


def test_locate_box_recovers_the_synthetic_cube():
    camera, mask, depth, centre, yaw, half = synthetic_scene()
    found = locate_box(camera, mask, depth, half, TABLE_TOP - 0.01, TABLE_TOP + 0.1)
    assert found is not None
    estimate, estimated_yaw = found
    assert np.linalg.norm(estimate - centre) < 0.002  # pixels are about 2 mm here
    assert abs(math.degrees(wrap_quarter(estimated_yaw - yaw))) < 1.5
    assert locate_box(camera, mask, depth, half, 1.5, 2.0) is None  # nothing in that band


def test_top_face_square_fit_and_box_pose_on_exact_points():
    centre, yaw, half = np.array([0.1, -0.2, 0.9]), math.radians(-35.0), 0.025
    grid = np.stack(np.meshgrid(np.linspace(-half, half, 41), np.linspace(-half, half, 41)), -1).reshape(-1, 2)
    c, s = math.cos(yaw), math.sin(yaw)
    face_xy = grid @ np.array([[c, s], [-s, c]]) + centre[:2]
    face = np.column_stack([face_xy, np.full(len(face_xy), centre[2] + half)])
    side = np.column_stack([face_xy[:200] * 1.01, np.linspace(centre[2] - half, centre[2] + half - 0.01, 200)])
    points = np.vstack([face, side])
    top, found_face = top_face(points)
    assert math.isclose(top, centre[2] + half) and len(found_face) == len(face)
    xy, fitted_yaw = square_fit(face)
    assert np.allclose(xy, centre[:2], atol=1e-4)
    assert abs(wrap_quarter(fitted_yaw - yaw)) < math.radians(0.2)
    estimate, estimated_yaw = box_pose(points, half)
    assert np.allclose(estimate, centre, atol=1e-4)
    assert abs(wrap_quarter(estimated_yaw - yaw)) < math.radians(0.2)
    few = box_pose(face[:5], half)  # too little of the face for a yaw
    assert few[1] is None and math.isclose(few[0][2], centre[2])


# ------------------------------------------------------------------------------ real frames


def body_yaw(env, body_id: int) -> float:
    w, x, y, z = env.sim.data.body_xquat[body_id]
    R = quat_to_matrix((x, y, z, w))
    assert R[2, 2] > 0.999  # upright
    return math.atan2(R[1, 0], R[0, 0])


def assert_located(found, true_centre, true_yaw, label):
    assert found is not None, f"{label}: not found"
    centre, yaw = found
    error_mm = 1000 * float(np.linalg.norm(centre - true_centre))
    assert error_mm < 5.0, f"{label}: centre off by {error_mm:.1f} mm"
    assert yaw is not None, f"{label}: no yaw"
    yaw_error = math.degrees(abs(wrap_quarter(yaw - true_yaw)))
    assert yaw_error < 3.0, f"{label}: yaw off by {yaw_error:.1f} degrees (modulo 90)"


@pytest.mark.parametrize("seed", range(8))
def test_locate_box_finds_both_stack_cubes_in_a_rendered_frame(seed):
    sim = simulation_for(get_task("stack"))
    sim.reset(seed)
    rgb, depth = sim.render()
    camera = sim.camera()
    truth = sim.truth().object_positions
    env = sim.env
    # The bands the Stack programs use: just above the table, below the (also green) arm links.
    cube_a = locate_box(camera, red_mask(rgb), depth, 0.02, TABLE_TOP - 0.01, TABLE_TOP + 0.105)
    cube_b = locate_box(camera, green_mask(rgb), depth, 0.025, TABLE_TOP - 0.01, TABLE_TOP + 0.065)
    assert_located(cube_a, truth["cubeA"], body_yaw(env, env.cubeA_body_id), f"seed {seed} cubeA")
    assert_located(cube_b, truth["cubeB"], body_yaw(env, env.cubeB_body_id), f"seed {seed} cubeB")


@pytest.mark.parametrize("seed", range(4))
def test_locate_box_finds_the_lift_cube_in_a_rendered_frame(seed):
    sim = simulation_for(get_task("lift"))
    sim.reset(seed)
    rgb, depth = sim.render()
    env = sim.env
    half = float(env.cube.size[2])
    mask = largest_component(red_mask(rgb))
    assert mask is not None
    found = locate_box(sim.camera(), mask, depth, half, TABLE_TOP - 0.01, TABLE_TOP + 4 * half)
    assert_located(found, sim.truth().object_positions["cube"], body_yaw(env, env.cube_body_id), f"seed {seed}")
