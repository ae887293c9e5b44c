"""robosuite's control step for a fixed-base arm, bit for bit, without robosuite's per-substep Python.

`LeanStep(env, observed)` stands in for `env.step(action)`. Per control step it does what robosuite 1.5
does, in the same order and with the same float operations:

- the first (policy) substep: `mj_step1`; the goals as robosuite's controllers set them (input clipping
  and scaling, the goal pose from the achieved pose in the base frame, the gripper's stateful
  `format_action`), computed with robosuite's own transform functions from the arm state its update()
  would read, or from the state it holds when robosuite skips that update (the first step after a reset);
  the arm's torques and the gripper command into `data.ctrl`; `mj_step2`;
- the other substeps in one compiled call: `mj_step1`, the arm state from MuJoCo into preallocated arrays
  (`mj_jacSite`, `mj_fullM`, robosuite's fancy-indexed copies), the torques, `mj_step2`;
- the torques are robosuite's run_controller: its own compiled kernels (`orientation_error`,
  `opspace_matrices`, `nullspace_torques`), the elementwise arithmetic around them in its element order,
  and its matrix-vector products, which it takes in numpy and this takes from compiled code in numpy's own
  BLAS library (`numpy_blas`), with the arguments numpy passes and robosuite's layouts (a layout picks the
  BLAS kernel, so the order of the sums), which `LeanStep` checks;
- after the substeps, `env.timestep`, `env.cur_time`, `env.done`, and `env._post_action(action)` where an
  env changes state there (Wipe removes the markers it wiped); elsewhere the reward, a function of the state,
  is computed when `reward` asks for it, before the next step, as robosuite computes it after the substeps.

Left out is what nothing reads: the refresh of every observable at every substep and the observation
dict (the `observed` observables are sampled on robosuite's own schedule instead, by a copy of their
shared timer), the robot's history buffers (`recent_*`, pushed on the policy substep and read only by
Wipe's reward: for Wipe the policy substep is robosuite's own `robot.control`), the gripper command's
recomputation at every substep (it depends on the goal only, so it is written once per step), and the
joint copies robosuite's controllers make for nothing. What this does not reproduce (another controller
or impedance mode, a moving base, observable noise or delay) is refused at construction with
`UnsupportedEnv`.
"""

from __future__ import annotations

import mujoco
import numpy as np
from robosuite.controllers.composite.composite_controller import CompositeController
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.environments.base import MujocoEnv
from robosuite.environments.manipulation.wipe import Wipe
from robosuite.robots.fixed_base_robot import FixedBaseRobot
from robosuite.utils import transform_utils as T
from robosuite.utils.observables import NO_CORRUPTION, NO_DELAY, NO_FILTER

from evo_aor.errors import UnsupportedEnv
from evo_aor.sim.numpy_blas import NUMPY_BLAS
from evo_aor.sim.osc_kernels import compiled_products, osc_substeps, osc_torques


class LeanStep:
    """The episode path's control step for one robosuite env; call `reset` after every `env.reset()`."""

    def __init__(self, env, observed: tuple[str, ...]):
        _check_env(env, observed)
        _check_blas(env.sim.model.nv)
        self.env = env
        self.observed = observed
        self.substeps = int(env.control_timestep / env.model_timestep)
        # robosuite's environments read the robot's history buffers (recent_*, pushed on the policy substep)
        # only in Wipe's reward; elsewhere they are left out.
        self._reads_history = isinstance(env, Wipe)
        # The reward is a function of the state after the step, so it can wait until asked, except where the
        # env changes state after a step: then robosuite's _post_action runs in the step. In robosuite 1.5 that
        # is Wipe (its reward removes the wiped markers, its _post_action updates the force bias), the one env
        # that overrides _post_action.
        self._post_action_in_step = type(env)._post_action is not MujocoEnv._post_action
        self._reward: float | None = None
        self.observation: dict[str, np.ndarray] = {}
        self._grippers: list[_Gripper] = []

    def reset(self, observation: dict) -> None:
        """Bind to the controllers robosuite built in this reset; `observation` is what `env.reset()` returned."""
        env = self.env
        self._model, self._data = env.sim.model._model, env.sim.data._data
        self._robot = env.robots[0]
        self._robot_action_dim = self._robot.action_dim
        self._composite = self._robot.composite_controller
        self._grippers = []
        for part, controller in self._composite.part_controllers.items():
            if not self._robot._enabled_parts.get(part, False):
                continue
            actuators = self._robot._ref_actuators_indexes_dict[part]
            split = self._composite._action_split_indexes[part]
            if isinstance(controller, OperationalSpaceController):
                self._arm = _Arm(self._model, self._data, controller, actuators, split)
            else:
                gripper = self._composite.grippers[part]
                self._grippers.append(_Gripper(self._model, controller, actuators, split, gripper))
        self._sensors = [env._observables[name] for name in self.observed]
        self._clock = _Clock(self._sensors, env.model_timestep)
        self.observation = {name: observation[name] for name in self.observed}

    def step(self, action) -> None:
        """One control step, as `env.step(action)` takes it; `reward` gives what it would return."""
        env, model, data = self.env, self._model, self._data
        if env.done:
            raise ValueError("executing action in terminated episode")
        if len(action) != env.action_dim:
            raise ValueError(
                f"environment got invalid action dimension -- expected {env.action_dim}, got {len(action)}"
            )
        env.timestep += 1
        samples = self._clock.samples(self.substeps)  # the substeps after which robosuite's observables sample
        mujoco.mj_step1(model, data)
        self._policy_substep(action)
        mujoco.mj_step2(model, data)
        done = 1
        for substep in sorted(samples):
            if substep >= done:
                self._arm.run(substep + 1 - done)
                done = substep + 1
            self.observation = {
                name: _observed_value(sensor) for name, sensor in zip(self.observed, self._sensors, strict=True)
            }
        if done < self.substeps:
            self._arm.run(self.substeps - done)
        env.cur_time += env.control_timestep
        if self._post_action_in_step:
            self._reward, _, _ = env._post_action(action)
        else:
            self._reward = None
            env.done = env.timestep >= env.horizon and not env.ignore_done  # the rest of robosuite's _post_action

    def reward(self, action) -> float:
        """robosuite's reward for the step just taken (ask before the next step)."""
        if self._reward is None:
            self._reward = self.env.reward(action)
        return self._reward

    def _policy_substep(self, action) -> None:
        """The first substep: robosuite's goals, then the commands from the state its controllers use."""
        robot_action = action[: self._robot_action_dim]
        if self._reads_history:
            self._robot.control(robot_action, policy_step=True)  # robosuite's own, history buffers included
            self._arm.aim()
            return
        arm = self._arm
        stale = not arm.controller.new_update  # robosuite skips its update then and uses what it holds
        if not stale:
            arm.hand_over()
        self._composite.update_state()
        arm.set_goal(robot_action)
        for gripper in self._grippers:
            gripper.set_goal(robot_action)
        arm.aim()
        if stale:
            arm.take_over()
        arm.apply(gather=not stale)
        arm.controller.new_update = True  # as robosuite's run_controller leaves it
        for gripper in self._grippers:
            gripper.apply(self._data)


class _Arm:
    """One OSC_POSE arm: index and gain constants, buffers MuJoCo fills, and robosuite's controller."""

    def __init__(self, model, data, controller: OperationalSpaceController, actuators: list[int], split):
        self.controller = controller
        self.start, self.end = split  # its part of the robot's action
        if controller._goal_update_mode != "achieved":
            raise UnsupportedEnv("only goals relative to the achieved pose (robosuite's default) are reproduced")
        self._origin_inverse = None
        self.dofs = np.array(controller.qvel_index, dtype=np.int64)
        self.qpos_index = np.array(controller.qpos_index, dtype=np.int64)
        self.actuators = np.array(actuators, dtype=np.int64)
        self.ctrl_low = model.actuator_ctrlrange[actuators, 0]
        self.ctrl_high = model.actuator_ctrlrange[actuators, 1]
        self.site = model.site(controller.ref_name).id
        centre = model.site(f"{controller.naming_prefix}{controller.part_name}_center").id
        if model.body_weldid[model.site_bodyid[centre]] != 0:
            raise UnsupportedEnv("the arm's base moves; the lean step needs a fixed base")
        self.kp, self.kd = controller.kp, controller.kd
        self.initial_joint = controller.initial_joint
        self._model_address, self._data_address = model._address, data._address
        # MuJoCo's arrays, viewed once (each attribute access builds a new view).
        self._qpos, self._qvel, self._qM, self._qfrc_bias = data.qpos, data.qvel, data.qM, data.qfrc_bias
        self._site_xpos, self._site_xmat, self._ctrl = data.site_xpos, data.site_xmat, data.ctrl
        nv = model.nv
        self._jacp, self._jacr = np.zeros((3, nv)), np.zeros((3, nv))  # the reference site's, all dofs
        self._centre_jacp, self._centre_jacr = np.zeros((3, nv)), np.zeros((3, nv))  # zero on a fixed base
        mujoco.mj_jacSite(model, data, self._centre_jacp, self._centre_jacr, centre)
        self._full_mass = np.zeros((nv, nv))
        # Every array robosuite's controller computes with is mirrored in the layout robosuite's has: its
        # kernels are compiled per layout, and the layout decides which BLAS kernel, so which order of sums, a
        # matrix-vector product runs (its mass matrix comes out of fancy indexing in Fortran order).
        c = controller
        self.ref_pos, self.ref_ori = np.zeros_like(c.ref_pos), np.zeros_like(c.ref_ori_mat)
        self.ref_vel_pos, self.ref_vel_ori = np.zeros_like(c.ref_pos_vel), np.zeros_like(c.ref_ori_vel)
        self.J_full, self.J_pos, self.J_ori = (np.zeros_like(j) for j in (c.J_full, c.J_pos, c.J_ori))
        self.joint_pos, self.joint_vel = np.zeros_like(c.joint_pos), np.zeros_like(c.joint_vel)
        self.mass = np.zeros_like(c.mass_matrix)

    def hand_over(self) -> None:
        """Fill the controller's reference pose (all a goal is computed from) as its update() would."""
        c = self.controller
        np.copyto(c.ref_pos, self._site_xpos[self.site])
        np.copyto(c.ref_ori_mat, self._site_xmat[self.site].reshape(3, 3))

    def take_over(self) -> None:
        """Use the state the controller holds (robosuite does, on the first step after a reset)."""
        c = self.controller
        for mine, held in (
            (self.ref_pos, c.ref_pos),
            (self.ref_ori, c.ref_ori_mat),
            (self.ref_vel_pos, c.ref_pos_vel),
            (self.ref_vel_ori, c.ref_ori_vel),
            (self.J_full, c.J_full),
            (self.J_pos, c.J_pos),
            (self.J_ori, c.J_ori),
            (self.joint_pos, c.joint_pos),
            (self.joint_vel, c.joint_vel),
            (self.mass, c.mass_matrix),
        ):
            np.copyto(mine, held)

    def set_goal(self, robot_action) -> None:
        """robosuite's OSC set_goal for a fixed-impedance delta in the base frame, from the achieved pose:
        its operations in its order (transform_utils), the base's inverse pose taken once per episode."""
        c = self.controller
        scaled = c.scale_action(robot_action[self.start : self.end])
        if self._origin_inverse is None:  # the base is fixed: every step would compute the same matrix
            self._origin_inverse = T.pose_inv(T.make_pose(c.origin_pos, c.origin_ori))
        world_frame = np.eye(4)
        world_frame[:3, 3] = c.ref_pos
        c.goal_pos = T.pose_in_A_to_pose_in_B(world_frame, self._origin_inverse)[:3, 3] + scaled[0:3]
        in_base = T.pose_in_A_to_pose_in_B(T.make_pose(c.ref_pos, c.ref_ori_mat), self._origin_inverse)[:3, :3]
        c.goal_ori = np.dot(T.quat2mat(T.axisangle2quat(scaled[3:6])), in_base)

    def aim(self) -> None:
        """This control step's goal in the world frame (the base is fixed, so it holds for every substep)."""
        c = self.controller
        self.desired_pos = c.origin_pos + np.dot(c.origin_ori, c.goal_pos)
        self.desired_ori = np.dot(c.origin_ori, c.goal_ori)

    def _kernel_arguments(self) -> tuple:
        """What both compiled kernels take after their first argument: MuJoCo's model and data, the
        arm's preallocated arrays, its goals (rebound every step, so gathered per call) and gains."""
        return (
            self._model_address, self._data_address, self.site, self._jacp, self._jacr, self._full_mass,
            self._qM, self._site_xpos, self._site_xmat, self._qpos, self._qvel, self.dofs, self.qpos_index,
            self._centre_jacp, self._centre_jacr, self._qfrc_bias, self.ref_pos, self.ref_ori, self.ref_vel_pos,
            self.ref_vel_ori, self.J_full, self.J_pos, self.J_ori, self.joint_pos, self.joint_vel, self.mass,
            self.desired_pos, self.desired_ori, self.kp, self.kd, self.initial_joint, self.ctrl_low, self.ctrl_high,
            self.actuators, self._ctrl,
        )  # fmt: skip

    def run(self, count: int) -> None:
        """`count` whole substeps (mj_step1, torques, mj_step2) in one compiled call."""
        osc_substeps(count, *self._kernel_arguments())

    def apply(self, gather: bool) -> None:
        """robosuite's OSC torques (uncoupled position and orientation, nullspace posture) into data.ctrl;
        `gather`: first take the arm's state from MuJoCo as robosuite's controller update does (else the
        state in place is used)."""
        osc_torques(gather, *self._kernel_arguments())


class _Gripper:
    """A gripper under robosuite's GRIP controller: its command depends on the goal only."""

    def __init__(self, model, controller: SimpleGripController, actuators: list[int], split, gripper):
        self.controller, self.gripper = controller, gripper
        self.start, self.end = split  # its part of the robot's action
        self.actuators = np.array(actuators, dtype=int)
        self.ctrl_low = model.actuator_ctrlrange[actuators, 0]
        self.ctrl_high = model.actuator_ctrlrange[actuators, 1]
        ctrl_range = np.stack([controller.actuator_min, controller.actuator_max], axis=-1)
        self.bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])  # as its run_controller computes them
        self.weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])

    def set_goal(self, robot_action) -> None:
        """robosuite's: the gripper model's stateful format_action, then the controller's scaling; the joint
        state its update() would copy on the way is read by nothing."""
        c = self.controller
        goal = self.gripper.format_action(robot_action[self.start : self.end])
        c.goal_qvel = c.scale_action(goal) if c.use_action_scaling else goal

    def apply(self, data) -> None:
        """robosuite's run_controller (the command is bias + weight * goal when scaled), clipped as
        robot.control clips; the joint state its update() would copy is read by nothing."""
        c = self.controller
        command = np.array(c.goal_qvel)
        if c.use_action_scaling:
            command = self.bias + self.weight * command
        c.new_update = True  # as its run_controller leaves it
        data.ctrl[self.actuators] = np.clip(command, self.ctrl_low, self.ctrl_high)


class _Clock:
    """The sampling timer robosuite's observables share (same rate, no delay), advanced as theirs is."""

    def __init__(self, sensors, model_timestep: float):
        first = sensors[0]
        self.elapsed, self.sampled = first._time_since_last_sample, first._sampled
        self.period, self.timestep = first._sampling_timestep, model_timestep
        for sensor in sensors:
            if (sensor._time_since_last_sample, sensor._sampled, sensor._sampling_timestep) != (
                self.elapsed,
                self.sampled,
                self.period,
            ):
                raise UnsupportedEnv(f"observable {sensor.name} keeps its own sampling schedule")

    def samples(self, substeps: int) -> set[int]:
        """Advance by a control step of `substeps`; the substeps after which the observables take a value."""
        taken = set()
        for substep in range(substeps):
            self.elapsed += self.timestep
            sample = not self.sampled and self.period >= self.elapsed
            if sample:
                self.sampled = True
            if self.elapsed >= self.period:
                sample = sample or not self.sampled
                self.elapsed %= self.period
                self.sampled = False
            if sample:
                taken.add(substep)
        return taken


def _observed_value(observable) -> np.ndarray:
    """What robosuite's Observable.update stores (noise, filter and delay are checked to be none)."""
    value = np.array(observable._sensor({}))
    return value[0] if len(value.shape) == 1 and value.shape[0] == 1 else value


def _check_env(env, observed: tuple[str, ...]) -> None:
    if len(env.robots) != 1 or not isinstance(env.robots[0], FixedBaseRobot):
        raise UnsupportedEnv("the lean step drives exactly one fixed-base robot")
    if type(env.robots[0].composite_controller) is not CompositeController:
        raise UnsupportedEnv("the lean step reproduces robosuite's BASIC composite controller only")
    controllers = env.robots[0].composite_controller.part_controllers
    for part, controller in controllers.items():
        _check_controller(part, controller)
    if sum(isinstance(c, OperationalSpaceController) for c in controllers.values()) != 1:
        raise UnsupportedEnv("the lean step drives exactly one arm")
    if not env.lite_physics:
        raise UnsupportedEnv("the lean step reproduces lite_physics=True (mj_step1/mj_step2 substeps)")
    if env.has_renderer or env.viewer is not None:
        raise UnsupportedEnv("the lean step does not drive robosuite's viewer")
    for name in observed:
        observable = env._observables[name]
        plain = (observable._corrupter, observable._filter, observable._delayer) == (NO_CORRUPTION, NO_FILTER, NO_DELAY)
        if not (plain and observable.is_enabled()):
            raise UnsupportedEnv(f"observable {name} is disabled or has noise, a filter or a delay")


_USE_ROBOSUITE = "run robosuite's step (--physics robosuite)"


def _check_blas(nv: int, draws: int = 200) -> None:
    """The compiled substep takes the matrix-vector products robosuite takes in numpy through numpy's own BLAS
    library: both must give the same sums here, for the shapes and layouts the substep uses (the same call
    does; a different kernel or argument order disagrees on most random draws)."""
    if NUMPY_BLAS is None:
        raise UnsupportedEnv(f"numpy's BLAS library was not found among the loaded libraries: {_USE_ROBOSUITE}")
    rng = np.random.default_rng(0)
    for _ in range(draws):
        site_jacobian = rng.standard_normal((3, nv)) * 10.0 ** rng.uniform(-2, 2, (3, nv))
        velocity = rng.standard_normal(nv)
        inertia = np.asfortranarray(rng.standard_normal((3, 3)) * 10.0 ** rng.uniform(-2, 2, (3, 3)))
        force = rng.standard_normal(3)
        jacobian = rng.standard_normal((6, 6))
        wrench = rng.standard_normal(6) * 10.0 ** rng.uniform(-2, 2, 6)
        numpy_sums = (np.dot(site_jacobian, velocity), np.dot(inertia, force), np.dot(jacobian.T, wrench))
        compiled_sums = compiled_products(site_jacobian, velocity, inertia, force, jacobian, wrench)
        if not all(np.array_equal(a, b) for a, b in zip(numpy_sums, compiled_sums, strict=True)):
            raise UnsupportedEnv(f"compiled and numpy matrix-vector products differ here: {_USE_ROBOSUITE}")


def _check_controller(part: str, controller) -> None:
    if isinstance(controller, OperationalSpaceController):
        c = controller
        plain = (
            c.impedance_mode == "fixed"
            and c.input_type == "delta"
            and c.input_ref_frame == "base"
            and c.use_ori
            and c.uncoupling
            and c.interpolator_pos is None
            and c.interpolator_ori is None
            and c.position_limits is None
            and c.orientation_limits is None
            and c.lite_physics
        )
        if not plain:
            raise UnsupportedEnv(f"{part}: only fixed-impedance OSC_POSE deltas in the base frame are reproduced")
    elif isinstance(controller, SimpleGripController):
        if controller.interpolator is not None:
            raise UnsupportedEnv(f"{part}: an interpolated gripper is not reproduced")
    else:
        raise UnsupportedEnv(f"{part}: {type(controller).__name__} is not reproduced (OSC_POSE and GRIP only)")
