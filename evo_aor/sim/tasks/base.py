"""What every task adapter provides, and the per-process simulation that runs it.

A `Task` (one file per task, as in robosuite) builds its robosuite env and reads the simulator's truth
for diagnostics: object positions and yaws, success, staged progress in [0, 1], finger contacts,
grasp state, how close the hand came to where it must act, and robosuite's early terminations.
Nothing a Task reads ever reaches a policy; policies see only proprioception and the camera.

`Simulation` is the env a worker process keeps for a task: built once (hard_reset=False, no robosuite
renderer), reset bit-identically from a seed, rendered lazily through `FrameRenderer`, stepped by the
lean control step (`evo_aor.sim.lean_control`, the default) or by robosuite's own `env.step`.
"""

from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from evo_aor.config import PHYSICS
from evo_aor.sim._robosuite import load_composite_controller_config, robosuite
from evo_aor.sim.camera import Camera
from evo_aor.sim.lean_control import LeanStep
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
    hand: ClassVar[str] = "a parallel gripper (Robotiq 2F-85)"  # what is on the arm, for the prompt
    prompt_notes: ClassVar[str] = ""  # task facts for the system prompt (see the class docstring)
    env_kwargs: ClassVar[dict] = {}

    @property
    def action_size(self) -> int:
        """Numbers in an action: dx dy dz, an axis-angle rotation, and the gripper if there is one."""
        return 7 if self.has_gripper else 6

    def make_env(self):
        """The robosuite env: UR5e, default OSC_POSE delta controller, no robosuite cameras."""
        return make_robosuite_env(self.robosuite_env, **self.env_kwargs)

    @abstractmethod
    def object_bodies(self, env) -> dict[str, int]:
        """The MuJoCo body of each object that is one (its pose gives the object's yaw)."""

    def object_positions(self, env) -> dict[str, np.ndarray]:
        """World positions of the task's objects (by default the centre of each object's body)."""
        return {name: env.sim.data.body_xpos[body] for name, body in self.object_bodies(env).items()}

    def object_yaws(self, env) -> dict[str, float]:
        """Yaw (radians, about world z) of each object's body: the heading of its x axis in the x-y plane."""
        return {name: _yaw(env.sim.data.body_xquat[body]) for name, body in self.object_bodies(env).items()}

    def reach_points(self, env) -> dict[str, np.ndarray]:
        """Where the hand must get to: by default the grasp objects (all objects if there are none)."""
        positions = self.object_positions(env)
        return {name: positions[name] for name in self.grasp_objects or self.objects}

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


def make_robosuite_env(env_name: str, **env_kwargs):
    """A robosuite env as every task builds it: UR5e, default OSC_POSE delta controller, no robosuite cameras."""
    return robosuite.make(
        env_name,
        robots="UR5e",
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
class SimState:
    """The simulator's truth after a step, for diagnostics only."""

    object_positions: dict[str, np.ndarray]
    object_yaws: dict[str, float]
    eef_pos: np.ndarray
    reach_distance: float  # end effector to the nearest of the task's reach points, metres
    finger_contacts: dict[str, bool]
    grasped: dict[str, bool]  # per grasp object
    success: bool
    staged_reward: float
    termination: tuple[str, str] | None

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
    joint noise, ...), each placement sampler, and the arena (Wipe's dirt path)."""
    samplers = (
        list(_placement_samplers(env.placement_initializer)) if getattr(env, "placement_initializer", None) else []
    )
    arena = env.model.mujoco_arena
    return [env, *samplers, *([arena] if hasattr(arena, "rng") else [])]


class Simulation:
    """A task's env in this process, reused across episodes and never rebuilt."""

    def __init__(self, task: Task, image_size: int = 256, physics: str = "lean"):
        if physics not in PHYSICS:
            raise ValueError(f"unknown physics {physics!r} (known: {', '.join(PHYSICS)})")
        self.task = task
        self.env = task.make_env()
        self.physics = physics
        self.lean = LeanStep(self.env, PROPRIOCEPTION) if physics == "lean" else None
        self.image_size = image_size
        sim = self.env.sim
        self.renderer = FrameRenderer(sim.model._model, sim.data._data, image_size, image_size)
        self.robot = self.env.robots[0]
        self.gripper = self.robot.gripper["right"]
        fingers = list(self.gripper.important_geoms["left_finger"]) + list(self.gripper.important_geoms["right_finger"])
        # A tool fixed to the arm (Wipe's) has no fingers: its own geoms are what touches things.
        self.finger_geoms = fingers if task.has_gripper else list(self.gripper.contact_geoms)
        self.action_low, self.action_high = (np.asarray(b, dtype=float) for b in self.env.action_spec)
        if len(self.action_low) != task.action_size:
            raise RuntimeError(
                f"{task.name}: robosuite's action has {len(self.action_low)} numbers, not {task.action_size}"
            )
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
        """Apply one control step; returns the env's reward."""
        if self.lean is not None:
            self.lean.step(action)
            reward = self.lean.reward(action)
            self._observation = self.lean.observation
        else:
            self._observation, reward, _, _ = self.env.step(action)
        self.step_count += 1
        return float(reward)

    def proprioception(self) -> dict:
        """What a policy may know about its own body."""
        obs = self._observation
        return {name.removeprefix("robot0_"): np.asarray(obs[name], dtype=float) for name in PROPRIOCEPTION}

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
        eef = np.array(env.sim.data.site_xpos[self.robot.eef_site_id["right"]])
        reach = [np.linalg.norm(eef - np.asarray(p)) for p in task.reach_points(env).values()]
        return SimState(
            object_positions={k: np.array(v) for k, v in task.object_positions(env).items()},
            object_yaws={k: float(v) for k, v in task.object_yaws(env).items()},
            eef_pos=eef,
            reach_distance=float(min(reach)) if reach else float("inf"),
            finger_contacts={
                name: bool(env.check_contact(self.finger_geoms, geoms)) for name, geoms in contact_geoms.items()
            },
            grasped={
                name: bool(env._check_grasp(gripper=self.gripper, object_geoms=contact_geoms[name]))
                for name in task.grasp_objects
            },
            success=task.success(env),
            staged_reward=float(task.staged_reward(env)),
            termination=task.termination(env),
        )

    def state_vector(self) -> np.ndarray:
        """Full physical state (qpos, qvel) and every body's world pose (fixed bodies placed at reset
        too, e.g. Door's door and Wipe's dirt markers), for determinism checks."""
        data = self.env.sim.data
        return np.concatenate([data.qpos, data.qvel, data.xpos.ravel(), data.xquat.ravel()]).copy()

    def state_digest(self) -> str:
        """A short hash of `state_vector`'s bytes: equal digests mean bit-identical states."""
        return hashlib.sha256(self.state_vector().tobytes()).hexdigest()[:16]
