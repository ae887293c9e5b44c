"""What every task adapter provides, and the per-process simulation that runs it.

A `Task` (one file per task, as in robosuite) builds its robosuite env and reads the simulator's truth
for diagnostics: object positions and yaws, success, staged progress in [0, 1], finger contacts,
grasp state, how close the hand came to where it must act, and robosuite's early terminations.
Nothing a Task reads ever reaches a policy; policies see only proprioception and the camera.

`Simulation` is the env a worker process keeps for a task: built once (hard_reset=False, no robosuite
renderer), reset bit-identically from a seed, rendered lazily through `FrameRenderer`, stepped by the
lean control step (`evo_aor.sim.lean_control`, the default) or by robosuite's own `env.step`.

Two-arm tasks (robosuite's TwoArm envs, two UR5e in robosuite's default "opposed" placement) keep the
single-arm conventions for every arm: a policy's actions are in the world frame, and the Simulation
turns them into each robot's base frame, where robosuite's OSC reads them (robosuite reports `eef_quat`
in the world frame already). The lean step
drives one robot, so two-arm tasks always run robosuite's own `env.step`.
"""

from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from evo_aor.config import PHYSICS
from evo_aor.sim._robosuite import load_composite_controller_config, quat2mat, robosuite
from evo_aor.sim.camera import Camera
from evo_aor.sim.lean_control import LeanStep
from evo_aor.sim.observation import ARM_FIELDS
from evo_aor.sim.rendering import FrameRenderer, FreeView

AGENT_CAMERA = "agentview"
SIDE_CAMERA = "side"  # diagnostic free view aimed where the task's action is; controllers never see it
CONTROL_FREQ = 20
PROPRIOCEPTION = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")  # the observables a policy gets


class Task(ABC):
    """A manipulation task: its robosuite model, what its objects are, and what success means.

    Task notes (`success_text`, `prompt_notes`) give the facts a first attempt needs: the objects'
    colours and sizes as they render in agentview, where things are (ranges over many resets), what
    success means in geometric terms, what the camera sees and where the robot base is. They state
    FACTS ONLY: never a failure mode, a pitfall, a strategy or a fix.
    """

    name: ClassVar[str]
    robosuite_env: ClassVar[str]
    default_horizon: ClassVar[int]
    horizon_source: ClassVar[str]  # where the horizon comes from (robosuite's benchmark, robomimic, ...)
    objects: ClassVar[tuple[str, ...]]  # feature-dict names; a policy reports `<name>_pos`
    grasp_objects: ClassVar[tuple[str, ...]] = ()  # what the gripper must pick up (none for door, wipe)
    watched_objects: ClassVar[tuple[str, ...]] = ()  # must not be moved (e.g. cubeB while placing)
    success_text: ClassVar[str]  # one sentence for prompts and README
    release_required: ClassVar[bool] = True  # success needs the gripper to let go (not for Lift)
    has_gripper: ClassVar[bool] = True  # False: a tool is fixed to the arm and the action has no gripper number
    arms: ClassVar[int] = 1  # robots in the env; two-arm tasks concatenate one action per arm
    # Two-arm tasks: the reach points each arm works on, for per-arm reach and progress (default: all).
    arm_objects: ClassVar[tuple[tuple[str, ...], ...]] = ()
    hand: ClassVar[str] = "a parallel gripper (Robotiq 2F-85)"  # what is on the arm, for the prompt
    prompt_notes: ClassVar[str] = ""  # task facts for the system prompt (see the class docstring)
    env_kwargs: ClassVar[dict] = {}

    @property
    def arm_action_size(self) -> int:
        """Numbers in one arm's action: dx dy dz, an axis-angle rotation, and the gripper if there is one."""
        return 7 if self.has_gripper else 6

    @property
    def action_size(self) -> int:
        """Numbers in an action: one arm's action per arm, arm 0's first."""
        return self.arms * self.arm_action_size

    @property
    def gripper_indices(self) -> tuple[int, ...]:
        """Where the gripper numbers sit in an action (none without a gripper)."""
        return tuple(arm * self.arm_action_size + 6 for arm in range(self.arms)) if self.has_gripper else ()

    def make_env(self):
        """The robosuite env: UR5e (one per arm), default OSC_POSE delta controller, no robosuite cameras."""
        return make_robosuite_env(self.robosuite_env, robots=self.arms, **self.env_kwargs)

    @abstractmethod
    def object_bodies(self, env) -> dict[str, int]:
        """The MuJoCo body of each object that is one (its pose gives the object's yaw)."""

    def object_positions(self, env) -> dict[str, np.ndarray]:
        """World positions of the task's objects (by default the centre of each object's body)."""
        return {name: env.sim.data.body_xpos[body] for name, body in self.object_bodies(env).items()}

    def object_yaws(self, env) -> dict[str, float]:
        """Yaw (radians, about world z) of each object's body: the heading of its x axis in the x-y plane."""
        return {name: _yaw(env.sim.data.body_xquat[body]) for name, body in self.object_bodies(env).items()}

    @property
    def hand_objects(self) -> tuple[str, ...]:
        """What the hand works on: the grasp objects, or every object where none is picked up (a door's handle)."""
        return self.grasp_objects or self.objects

    def reach_points(self, env) -> dict[str, np.ndarray]:
        """Where the hand must get to: by default its hand objects."""
        positions = self.object_positions(env)
        return {name: positions[name] for name in self.hand_objects}

    def arm_reach_distance(self, env, arm: int, eef: np.ndarray) -> float:
        """How far arm `arm`'s end effector is from where it must act: the nearest of its reach points."""
        points = self.reach_points(env)
        names = self.arm_objects[arm] if self.arm_objects else tuple(points)
        return min((float(np.linalg.norm(eef - np.asarray(points[n]))) for n in names), default=float("inf"))

    def hand_geoms(self, env, arm: int) -> list[str]:
        """The geoms of arm `arm`'s hand that touch things: its fingers, or a fixed tool's own geoms."""
        gripper = env.robots[arm].gripper["right"]
        if not self.has_gripper:
            return list(gripper.contact_geoms)
        return list(gripper.important_geoms["left_finger"]) + list(gripper.important_geoms["right_finger"])

    @abstractmethod
    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        """Contact geoms of each thing the hand may touch, for finger-contact diagnostics."""

    @abstractmethod
    def staged_reward(self, env) -> float:
        """Progress in [0, 1] (reach, grasp, lift, place, ...); 1.0 at success."""

    def success(self, env) -> bool:
        return bool(env._check_success())

    def termination(self, env) -> tuple[str, str] | None:
        """robosuite's early end of a failed episode, as (failure category, one-line reason); None goes on."""
        return None

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        """The diagnostic view of this episode: from the side, aimed at the objects' start."""
        centre = np.mean(list(object_positions.values()), axis=0) + np.array([0.0, 0.0, 0.08])
        return FreeView(SIDE_CAMERA, tuple(float(v) for v in centre), distance=0.75, azimuth=90.0, elevation=-12.0)


_UNSTABLE = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)


def physics_for(task: Task, physics: str) -> str:
    """The control step `task`'s episodes run when `physics` is asked for: the lean step drives one robot,
    so a two-arm task runs robosuite's own step."""
    return physics if task.arms == 1 else "robosuite"


def physics_note(task: Task, physics: str) -> str | None:
    """A line for the user where `task` cannot run the control step asked for."""
    if physics_for(task, physics) == physics:
        return None
    return (
        f"note: {task.name} has {task.arms} arms and the lean step drives one robot: "
        "its episodes run robosuite's env.step"
    )


def make_robosuite_env(env_name: str, robots: int = 1, **env_kwargs):
    """A robosuite env as every task builds it: UR5e (`robots` of them), default OSC_POSE delta controller,
    no robosuite cameras."""
    return robosuite.make(
        env_name,
        robots="UR5e" if robots == 1 else ["UR5e"] * robots,
        controller_configs=load_composite_controller_config(robot="UR5e"),
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        use_object_obs=True,
        hard_reset=False,
        ignore_done=True,  # the episode loop owns the horizon
        control_freq=CONTROL_FREQ,
        horizon=10**9,
        # Construction draws (Lift's cube size) use this seed, so every worker builds the same model.
        seed=0,
        **env_kwargs,
    )


@dataclass(frozen=True)
class ArmState:
    """One arm's part of the simulator's truth after a step."""

    eef_pos: np.ndarray
    reach_distance: float  # to the nearest of this arm's reach points, metres
    finger_contacts: dict[str, bool]  # this arm's hand touching each thing
    grasped: dict[str, bool]  # this arm's gripper holding each grasp object
    progress: float  # in [0, 1]: reach (1 - tanh(10 d)), then holding one of the grasp objects


@dataclass(frozen=True)
class SimState:
    """The simulator's truth after a step, for diagnostics only."""

    object_positions: dict[str, np.ndarray]
    object_yaws: dict[str, float]
    eef_pos: np.ndarray  # arm 0's
    reach_distance: float  # end effector to the nearest of the task's reach points, metres (nearest arm)
    finger_contacts: dict[str, bool]  # any arm's hand
    grasped: dict[str, bool]  # per grasp object, by any arm
    success: bool
    staged_reward: float
    termination: tuple[str, str] | None
    arms: tuple[ArmState, ...] = ()

    @property
    def holding(self) -> bool:
        return any(self.grasped.values())


def _yaw(quat_wxyz) -> float:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def seed_env(env, seed: int) -> None:
    """Make `env`'s next reset the initial state of `seed`, whatever ran before."""
    rng = np.random.default_rng(seed)
    # robosuite seeds once at construction; samplers and the arena keep their own generators.
    for holder in _generator_holders(env):
        holder.rng = rng


def _placement_samplers(sampler):
    """The sampler and, for composite samplers, every sampler inside it (none for an env without one)."""
    if sampler is None:
        return
    yield sampler
    for child in getattr(sampler, "samplers", {}).values():
        yield from _placement_samplers(child)


def _generator_holders(env) -> list:
    """Everything in a robosuite env that draws from its own generator at reset: the env (robot
    joint noise, ...), each placement sampler, the arena (Wipe's dirt path) and the objects (a
    hammer's flip, in Handover and Transport)."""
    samplers = (
        list(_placement_samplers(env.placement_initializer)) if getattr(env, "placement_initializer", None) else []
    )
    arena = env.model.mujoco_arena
    objects = [obj for obj in env.model.mujoco_objects if hasattr(obj, "rng")]
    return [env, *samplers, *([arena] if hasattr(arena, "rng") else []), *objects]


class Simulation:
    """A task's env in this process, reused across episodes and never rebuilt."""

    def __init__(self, task: Task, image_size: int = 256, physics: str = "lean"):
        if physics not in PHYSICS:
            raise ValueError(f"unknown physics {physics!r} (known: {', '.join(PHYSICS)})")
        self.task = task
        self.env = task.make_env()
        self.physics = physics_for(task, physics)
        self.lean = LeanStep(self.env, PROPRIOCEPTION) if self.physics == "lean" else None
        self.image_size = image_size
        sim = self.env.sim
        self.renderer = FrameRenderer(sim.model._model, sim.data._data, image_size, image_size)
        self.robots = list(self.env.robots)
        self.robot = self.robots[0]
        self.grippers = [robot.gripper["right"] for robot in self.robots]
        self.hand_geoms = [task.hand_geoms(self.env, arm) for arm in range(task.arms)]
        self.finger_geoms = [geom for geoms in self.hand_geoms for geom in geoms]
        self.action_low, self.action_high = (np.asarray(b, dtype=float) for b in self.env.action_spec)
        if len(self.action_low) != task.action_size:
            raise RuntimeError(
                f"{task.name}: robosuite's action has {len(self.action_low)} numbers, not {task.action_size}"
            )
        # Base-to-world rotations of the robots: robosuite's OSC reads deltas in each robot's base frame,
        # which for a single arm is the world's (eef_quat it reports in the world frame).
        self._base_rotations = [base_rotation(self.env, robot) for robot in self.robots] if task.arms > 1 else None
        self.control_period = 1.0 / CONTROL_FREQ
        self._observation: dict | None = None
        self.step_count = 0

    def reset(self, seed: int) -> dict:
        """Reset to the initial state of `seed`, bit for bit, whatever ran before."""
        seed_env(self.env, seed)
        self._observation = self.env.reset()
        if self.lean is not None:
            self.lean.reset(self._observation)
        self.step_count = 0
        self.side_view = self.task.side_view(self.task.object_positions(self.env))
        return self.proprioception()

    def step(self, action: np.ndarray) -> float:
        """Apply one control step (world-frame deltas); returns the env's reward."""
        if self._base_rotations is not None:
            action = _to_base_frames(action, self._base_rotations, self.task.arm_action_size)
        if self.lean is not None:
            self.lean.step(action)
            reward = self.lean.reward(action)
            self._observation = self.lean.observation
        else:
            self._observation, reward, _, _ = self.env.step(action)
        self.step_count += 1
        return float(reward)

    def unstable(self) -> bool:
        """Whether MuJoCo has found NaN, inf or huge positions, velocities or accelerations since the last
        reset: it then resets the simulation itself, and the episode no longer follows its actions."""
        warnings = self.env.sim.data._data.warning
        return any(int(warnings[kind].number) > 0 for kind in _UNSTABLE)

    def proprioception(self) -> dict:
        """What a policy may know about its own body: arm 0's under their own names, arm i's (two-arm
        tasks) as `arm<i>_<name>`; robosuite reports every arm's orientation in the world frame."""
        obs = self._observation
        proprio = {}
        for arm in range(self.task.arms):
            prefix = "" if arm == 0 else f"arm{arm}_"
            for name in ARM_FIELDS:  # robosuite's robot<i>_<name>
                value = obs.get(f"robot{arm}_{name}")
                proprio[prefix + name] = np.zeros(0) if value is None else np.asarray(value, dtype=float)
        return proprio

    def render(self, camera_name: str = AGENT_CAMERA) -> tuple[np.ndarray, np.ndarray]:
        if camera_name == SIDE_CAMERA:
            return self.renderer.render_view(self.side_view)
        return self.renderer.render(camera_name)

    def camera(self, camera_name: str = AGENT_CAMERA) -> Camera:
        if camera_name == SIDE_CAMERA:
            return self.renderer.view_camera(self.side_view)
        return self.renderer.camera(camera_name)

    @property
    def render_count(self) -> int:
        return self.renderer.render_count

    def truth(self) -> SimState:
        """The simulator's state for diagnostics; never handed to a policy."""
        env, task = self.env, self.task
        contact_geoms = task.object_contact_geoms(env)
        arms = tuple(self._arm_state(arm, contact_geoms) for arm in range(task.arms))
        return SimState(
            object_positions={k: np.array(v) for k, v in task.object_positions(env).items()},
            object_yaws={k: float(v) for k, v in task.object_yaws(env).items()},
            eef_pos=arms[0].eef_pos,
            reach_distance=min(arm.reach_distance for arm in arms),
            finger_contacts={name: any(arm.finger_contacts[name] for arm in arms) for name in contact_geoms},
            grasped={name: any(arm.grasped[name] for arm in arms) for name in task.grasp_objects},
            success=task.success(env),
            staged_reward=float(task.staged_reward(env)),
            termination=task.termination(env),
            arms=arms,
        )

    def _arm_state(self, arm: int, contact_geoms: dict[str, list[str]]) -> ArmState:
        env, task = self.env, self.task
        eef = np.array(env.sim.data.site_xpos[self.robots[arm].eef_site_id["right"]])
        reach = task.arm_reach_distance(env, arm, eef)
        grasped = {
            name: bool(env._check_grasp(gripper=self.grippers[arm], object_geoms=contact_geoms[name]))
            for name in task.grasp_objects
        }
        progress = 1 - math.tanh(10.0 * reach)
        if task.grasp_objects:
            progress = 0.5 * progress + 0.5 * any(grasped.values())
        return ArmState(
            eef_pos=eef,
            reach_distance=reach,
            finger_contacts={
                name: bool(env.check_contact(self.hand_geoms[arm], geoms)) for name, geoms in contact_geoms.items()
            },
            grasped=grasped,
            progress=float(progress),
        )

    def state_vector(self) -> np.ndarray:
        """Full physical state (qpos, qvel) and every body's world pose (fixed bodies placed at reset
        too, e.g. Door's door and Wipe's dirt markers), for determinism checks."""
        data = self.env.sim.data
        return np.concatenate([data.qpos, data.qvel, data.xpos.ravel(), data.xquat.ravel()]).copy()

    def state_digest(self) -> str:
        """A short hash of `state_vector`'s bytes: equal digests mean bit-identical states."""
        return hashlib.sha256(self.state_vector().tobytes()).hexdigest()[:16]


def base_rotation(env, robot) -> np.ndarray:
    """The rotation from `robot`'s base frame to the world (its base never moves)."""
    body = env.sim.model.body_name2id(robot.robot_model.root_body)
    return quat2mat(np.roll(env.sim.data.body_xquat[body], -1))  # MuJoCo's w, x, y, z to x, y, z, w


def _to_base_frames(action: np.ndarray, rotations: list[np.ndarray], arm_size: int) -> np.ndarray:
    """A world-frame action (per arm: translation, axis-angle rotation, gripper) in each robot's base frame."""
    converted = np.array(action, dtype=float)
    for arm, rotation in enumerate(rotations):
        start = arm * arm_size
        for part in (slice(start, start + 3), slice(start + 3, start + 6)):
            converted[part] = rotation.T @ converted[part]
    return converted
