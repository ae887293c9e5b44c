"""Facts of a task's robot, gripper and camera, measured from the simulation models for the prompts.

What a first program needs and cannot guess: how far the fingertips reach below `obs.eef_pos`, where
the arm's wrist, forearm and elbow are above and behind the hand, how wide the gripper opens, what
`obs.gripper_qpos` reads open, closed on nothing and closed on an object of the task's size, how far
one step of the action moves the hand, and where the agentview camera is and which way it looks.
Measured once per task and process in a fresh env (seed 0, the robot at its start, nothing touched),
with the controller's own settings read from robosuite.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from evo_aor.sim.tasks.base import AGENT_CAMERA, Task, _generator_holders, base_rotation

OPEN, CLOSE = -1.0, 1.0
GRIPPER_STEPS = 20  # control steps to open or close fully (closing takes about 10)
MOTION_STEPS = 8
WRIST_LINKS = ("wrist_1_link", "wrist_2_link", "wrist_3_link")  # the UR5e's, from the forearm to the hand


@dataclass(frozen=True)
class TaskFacts:
    """The measured facts; `text()` is the system prompt's section."""

    translation_limit_m: float  # a translation number of 1.0 asks for this offset (the OSC's output_max)
    rotation_limit_rad: float
    kp: float
    first_step_m: float  # end-effector travel in the first step at 1.0
    steady_step_m: float  # ... once it is moving
    camera_position: tuple[float, float, float]
    camera_forward: tuple[float, float, float]
    camera_right: tuple[float, float, float]  # world direction of the image's +column
    camera_up: tuple[float, float, float]  # world direction of the image's top
    fovy_deg: float
    arm: dict  # arm 0's wrist, forearm and elbow at reset
    gripper: dict | None  # None for a hand without fingers

    def text(self) -> str:
        lines = [
            f"- Action scale (robosuite's OSC_POSE settings): a translation number of 1.0 asks for an offset of "
            f"{self.translation_limit_m * 100:.0f} cm and a rotation number of 1.0 for {self.rotation_limit_rad:g} "
            f"rad from where the hand is, set anew each step; with the controller's stiffness (kp {self.kp:g}) the "
            f"end effector moves {self.first_step_m * 100:.1f} cm in the first step at 1.0 and about "
            f"{self.steady_step_m * 100:.1f} cm per step once moving, roughly in proportion below 1.0.",
            f"- The agentview camera is at ({_xyz(self.camera_position)}) m, looking along "
            f"({_xyz(self.camera_forward)}) ({_tilt(self.camera_forward)}), vertical field of view "
            f"{self.fovy_deg:g} degrees; the image's right is "
            f"world ({_xyz(self.camera_right)}) and its top is world ({_xyz(self.camera_up)}).",
            _arm_line(self.arm),
        ]
        if self.gripper is not None:
            lines += _gripper_lines(self.gripper)
        return "\n".join(lines)


def _arm_line(a: dict) -> str:
    low, high = a["wrist_heights_m"]
    arm = "The arm" if a["arms"] == 1 else "Arm 0"
    pointing = "down" if a["hand_axis"][2] < -0.95 else f"along ({_xyz(a['hand_axis'])})"
    return (
        f"- {arm} above its hand, at reset (its collision shapes; the hand points {pointing}): the wrist's three links "
        f"fill the heights from {round(low * 100)} to {round(high * 100)} cm above `obs.eef_pos`, within "
        f"{a['wrist_radius_m'] * 100:.0f} cm of it horizontally; the forearm, about "
        f"{a['forearm_thickness_m'] * 100:.0f} cm thick, joins the wrist at ({_xyz(a['wrist_offset'])}) m from "
        f"`obs.eef_pos` (world ({_xyz(a['wrist'])})) "
        f"and rises to the elbow at world ({_xyz(a['elbow'])}); the upper arm goes down from there to the shoulder "
        f"at world ({_xyz(a['shoulder'])})."
    )


def _gripper_lines(g: dict) -> list[str]:
    closed_on = "; ".join(
        f"{name} ({width * 100:.1f} cm across its narrowest part) about {value:.2f}"
        for name, (width, value) in g["closed_on"].items()
    )
    on_objects = f": {closed_on} (read off the closing sweep at those widths)" if closed_on else ""
    return [
        f"- The fingertips reach {g['reach_open_m'] * 100:.1f} cm below `obs.eef_pos` with the gripper open "
        f"({g['reach_closed_m'] * 100:.1f} cm closed). Open, the finger pads are {g['opening_m'] * 100:.1f} cm "
        f"apart; closed on nothing they stop {g['closed_gap_m'] * 100:.1f} cm apart; closing from open takes "
        f"about {g['close_steps']} steps.",
        f"- The open hand's collision shapes (palm, knuckles, fingers) span {g['outer_width_m'] * 100:.1f} cm along "
        f"the direction the pads close in and {g['outer_depth_m'] * 100:.1f} cm across it.",
        f"- `obs.gripper_qpos` ({len(g['open'])} joint angles, rad): open {_vector(g['open'])}; closed on "
        f"nothing {_vector(g['closed_empty'])}. Its first number runs from {g['open'][0]:.2f} (open) to "
        f"{g['closed_empty'][0]:.2f} (closed on nothing); closed on an object it stops in between{on_objects}.",
    ]


@functools.cache
def measure(task: Task) -> TaskFacts:
    """The facts of `task`, measured in a new env of it (cached per process)."""
    env = task.make_env()
    rng = np.random.default_rng(0)
    for holder in _generator_holders(env):
        holder.rng = rng
    env.reset()
    camera = _camera(env)
    arm = _arm(env)
    gripper = _gripper(env, task) if task.has_gripper else None
    env.reset()
    first, steady = _motion(env, task)
    controller = env.robots[0].part_controllers["right"]
    return TaskFacts(
        translation_limit_m=float(controller.output_max[0]),
        rotation_limit_rad=float(controller.output_max[3]),
        kp=float(np.asarray(controller.kp)[0]),
        first_step_m=first,
        steady_step_m=steady,
        arm=arm,
        gripper=gripper,
        **camera,
    )


def _camera(env) -> dict:
    model, data = env.sim.model._model, env.sim.data._data
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, AGENT_CAMERA)
    axes = data.cam_xmat[cam].reshape(3, 3)  # columns: camera x (image right), y (image up), z (backwards)
    return {
        "camera_position": _rounded(data.cam_xpos[cam]),
        "camera_forward": _rounded(-axes[:, 2]),
        "camera_right": _rounded(axes[:, 0]),
        "camera_up": _rounded(axes[:, 1]),
        "fovy_deg": float(model.cam_fovy[cam]),
    }


def _arm(env) -> dict:
    """Where arm 0's links are at reset, from its bodies' frames and collision shapes."""
    model, data = env.sim.model._model, env.sim.data._data
    robot = env.robots[0]
    prefix = robot.robot_model.naming_prefix
    eef = data.site_xpos[robot.eef_site_id["right"]]

    def body(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + name)

    def shapes(bodies: list[int]) -> list[int]:
        return [g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies and model.geom_contype[g]]

    wrist = shapes([body(name) for name in WRIST_LINKS])
    forearm = shapes([body("forearm_link")])
    low, high = _extent(model, data, wrist, np.array([0.0, 0.0, 1.0]))
    radius = max(
        float(np.hypot(*(data.geom_xpos[g][:2] - eef[:2]))) + float(np.max(model.geom_aabb[g][3:])) for g in wrist
    )
    joint = data.xpos[body(WRIST_LINKS[0])]
    return {
        "arms": len(env.robots),
        "hand_axis": _rounded(data.site_xmat[robot.eef_site_id["right"]].reshape(3, 3)[:, 2], 2),  # fingers' way
        "wrist_heights_m": (low - float(eef[2]), high - float(eef[2])),
        "wrist_radius_m": radius,
        "forearm_thickness_m": 2.0 * float(min(model.geom_aabb[g][3:].min() for g in forearm)),
        "wrist_offset": _rounded(joint - eef, 2),
        "wrist": _rounded(joint, 2),
        "elbow": _rounded(data.xpos[body("forearm_link")], 2),
        "shoulder": _rounded(data.xpos[body("shoulder_link")], 2),
    }


def _gripper(env, task: Task) -> dict:
    model, data = env.sim.model._model, env.sim.data._data
    robot = env.robots[0]
    gripper = robot.gripper["right"]
    site = robot.eef_site_id["right"]
    pads = [_geom(model, gripper.important_geoms[side][0]) for side in ("left_fingerpad", "right_fingerpad")]
    fingers = [_geom(model, n) for side in ("left_finger", "right_finger") for n in gripper.important_geoms[side]]
    half_thickness = float(model.geom_size[pads[0]][1])

    def gap() -> float:
        return float(np.linalg.norm(data.geom_xpos[pads[0]] - data.geom_xpos[pads[1]])) - 2 * half_thickness

    def reach() -> float:
        lowest, _ = _extent(model, data, fingers, np.array([0.0, 0.0, 1.0]))
        return float(data.site_xpos[site][2] - lowest)

    for _ in range(GRIPPER_STEPS):
        observation, *_ = env.step(_action(task, grip=OPEN))
    opened = observation["robot0_gripper_qpos"].copy()
    opening, reach_open = gap(), reach()
    closing_axis = _unit(data.geom_xpos[pads[0]] - data.geom_xpos[pads[1]])
    across = _unit(np.cross(closing_axis, [0.0, 0.0, 1.0]))
    shapes = [_geom(model, name) for name in gripper.contact_geoms]
    outer_width, outer_depth = _span(model, data, shapes, closing_axis), _span(model, data, shapes, across)
    sweep = [(opening, float(opened[0]))]
    steps = GRIPPER_STEPS
    for step in range(GRIPPER_STEPS):
        observation, *_ = env.step(_action(task, grip=CLOSE))
        sweep.append((gap(), float(observation["robot0_gripper_qpos"][0])))
        if steps == GRIPPER_STEPS and abs(sweep[-1][0] - sweep[-2][0]) < 2e-4:
            steps = step
    closed = observation["robot0_gripper_qpos"].copy()
    gaps, values = np.array([g for g, _ in sweep]), np.array([v for _, v in sweep])
    order = np.argsort(gaps)
    closed_on = {}
    for name in task.hand_objects:
        width = _narrowest_width(env, task, name)
        closed_on[name] = (width, float(np.interp(width, gaps[order], values[order])))
    return {
        "open": _rounded(opened, 2),
        "closed_empty": _rounded(closed, 2),
        "opening_m": opening,
        "closed_gap_m": gap(),
        "reach_open_m": reach_open,
        "reach_closed_m": reach(),
        "close_steps": steps,
        "closed_on": closed_on,
        "outer_width_m": outer_width,
        "outer_depth_m": outer_depth,
    }


def _span(model, data, geoms: list[int], axis: np.ndarray) -> float:
    """How far the geoms' oriented bounding boxes reach along `axis`, together."""
    low, high = _extent(model, data, geoms, axis)
    return high - low


def _extent(model, data, geoms: list[int], axis: np.ndarray) -> tuple[float, float]:
    """The lowest and highest coordinate along `axis` (a unit vector) of the geoms' oriented bounding boxes."""
    low, high = np.inf, -np.inf
    for geom in geoms:
        rotation = data.geom_xmat[geom].reshape(3, 3)
        centre = (data.geom_xpos[geom] + rotation @ model.geom_aabb[geom][:3]) @ axis
        half = np.abs(rotation.T @ axis) @ model.geom_aabb[geom][3:]
        low, high = min(low, centre - half), max(high, centre + half)
    return float(low), float(high)


def _unit(vector: np.ndarray) -> np.ndarray:
    return vector / np.linalg.norm(vector)


def _motion(env, task: Task) -> tuple[float, float]:
    """End-effector travel per step at a translation number of 1.0 along arm 0's base x (the world's x for
    a single arm; the raw env takes base-frame deltas)."""
    start = env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]].copy()
    base_x = base_rotation(env, env.robots[0])[:, 0]
    travel = []
    for _ in range(MOTION_STEPS):
        action = _action(task, grip=OPEN)
        action[0] = 1.0
        observation, *_ = env.step(action)
        now = observation["robot0_eef_pos"]
        travel.append(float((now - start) @ base_x))
        start = now.copy()
    return travel[0], float(np.median(travel[-3:]))


def _narrowest_width(env, task: Task, name: str) -> float:
    """The smallest horizontal extent among an object's collision geoms (its bounding boxes)."""
    model = env.sim.model._model
    widths = []
    for geom_name in task.object_contact_geoms(env)[name]:
        geom = _geom(model, geom_name)
        half = model.geom_aabb[geom][3:]
        widths.append(2.0 * float(min(half[0], half[1])))
    return min(widths)


def _action(task: Task, grip: float) -> np.ndarray:
    action = np.zeros(task.action_size)
    action[list(task.gripper_indices)] = grip
    return action


def _geom(model, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def _rounded(vector, digits: int = 3) -> tuple[float, ...]:
    return tuple(round(float(v), digits) + 0.0 for v in vector)


def _xyz(vector) -> str:
    return ", ".join(f"{v:+.2f}" for v in vector)


def _vector(vector) -> str:
    return "[" + ", ".join(f"{v:.2f}" for v in vector) + "]"


def _tilt(forward) -> str:
    down = math.degrees(math.asin(-forward[2]))
    return f"{down:.0f} degrees below the horizontal"
