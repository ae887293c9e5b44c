"""robosuite's control step for a fixed-base arm, bit for bit, without robosuite's per-substep Python.

`LeanStep(env, observed)` stands in for `env.step(action)`. Per control step it does what robosuite 1.5
does, in the same order and with the same float operations:

- each of the `control_timestep / model_timestep` substeps runs `mj_step1`, writes the arm's OSC torques
  and the gripper command to `data.ctrl`, then `mj_step2`;
- on the first (policy) substep robosuite's own controllers set the goals (`set_goal`: input clipping and
  scaling, the goal pose in the base frame, the gripper's stateful `format_action`); the arm state they
  read comes from MuJoCo as their update() would fill it, or is the state they hold when robosuite would
  skip that update (the first step after a reset);
- the torques come from robosuite's own compiled kernels (`orientation_error`, `opspace_matrices`,
  `nullspace_torques`) on arrays MuJoCo fills in place (`mj_jacSite`, `mj_fullM`), with the elementwise
  arithmetic and copies around them compiled alongside, and the matrix-vector products robosuite takes in
  numpy taken in numpy (its BLAS, with robosuite's array layouts, so the sums run in the same order);
- after the substeps, `env.timestep`, `env.cur_time` and `env._post_action(action)`: the reward and
  whatever a task does there (Wipe removes wiped markers, PickPlace and NutAssembly record placed objects).

Left out is what nothing reads: the refresh of every observable at every substep and the observation
dict (the `observed` observables are sampled on robosuite's own schedule instead, by a copy of their
shared timer), the robot's history buffers (`recent_*`, pushed on the policy substep and read only by
Wipe's reward: for Wipe the policy substep is robosuite's own `robot.control`), and the gripper command's
recomputation at every substep (it depends on the goal only, so it is written once per step). What this
does not reproduce (another controller or impedance mode, a moving base, observable noise or delay) is
refused at construction with `UnsupportedEnv`.
"""

from __future__ import annotations

import mujoco
import numba
import numpy as np
from robosuite.controllers.composite.composite_controller import CompositeController
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.environments.manipulation.wipe import Wipe
from robosuite.robots.fixed_base_robot import FixedBaseRobot
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error
from robosuite.utils.observables import NO_CORRUPTION, NO_DELAY, NO_FILTER


class UnsupportedEnv(ValueError):
    """The env uses something the lean step does not reproduce; str is one line."""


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
        self.observation: dict[str, np.ndarray] = {}
        self._arms: list[_Arm] = []
        self._grippers: list[_Gripper] = []

    def reset(self, observation: dict) -> None:
        """Bind to the controllers robosuite built in this reset; `observation` is what `env.reset()` returned."""
        env = self.env
        self._model, self._data = env.sim.model._model, env.sim.data._data
        self._robot = env.robots[0]
        self._composite = self._robot.composite_controller
        self._arms, self._grippers = [], []
        for part, controller in self._composite.part_controllers.items():
            if not self._robot._enabled_parts.get(part, False):
                continue
            actuators = self._robot._ref_actuators_indexes_dict[part]
            if isinstance(controller, OperationalSpaceController):
                self._arms.append(_Arm(self._model, self._data, controller, actuators))
            else:
                self._grippers.append(_Gripper(self._model, controller, actuators))
        self._sensors = [env._observables[name] for name in self.observed]
        self._clock = _Clock(self._sensors, env.model_timestep)
        self.observation = {name: observation[name] for name in self.observed}

    def step(self, action) -> float:
        """One control step, as `env.step(action)`; returns robosuite's reward."""
        env, model, data = self.env, self._model, self._data
        if env.done:
            raise ValueError("executing action in terminated episode")
        if len(action) != env.action_dim:
            raise ValueError(
                f"environment got invalid action dimension -- expected {env.action_dim}, got {len(action)}"
            )
        env.timestep += 1
        mujoco.mj_step1(model, data)
        self._policy_substep(action)
        mujoco.mj_step2(model, data)
        self._sample()
        for _ in range(self.substeps - 1):
            mujoco.mj_step1(model, data)
            for arm in self._arms:
                arm.observe(model, data)
                arm.apply(gather=True)
            mujoco.mj_step2(model, data)
            self._sample()
        env.cur_time += env.control_timestep
        reward, _, _ = env._post_action(action)
        return reward

    def _policy_substep(self, action) -> None:
        """The first substep: robosuite's goals, then the commands from the state its controllers use."""
        model, data = self._model, self._data
        robot_action = action[: self._robot.action_dim]
        if self._reads_history:
            self._robot.control(robot_action, policy_step=True)  # robosuite's own, history buffers included
            for arm in self._arms:
                arm.aim()
            return
        held = [not arm.controller.new_update for arm in self._arms]  # robosuite skips its update then
        for arm, stale in zip(self._arms, held, strict=True):
            if not stale:
                arm.observe(model, data)
                arm.hand_over(data)
        self._composite.update_state()
        self._composite.set_goal(robot_action)
        for arm, stale in zip(self._arms, held, strict=True):
            arm.aim()
            if stale:
                arm.take_over()
            arm.apply(gather=not stale)
            arm.controller.new_update = True  # as robosuite's run_controller leaves it
        for gripper in self._grippers:
            gripper.apply(data)

    def _sample(self) -> None:
        if self._clock.tick():
            self.observation = {
                name: _observed_value(sensor) for name, sensor in zip(self.observed, self._sensors, strict=True)
            }


class _Arm:
    """One OSC_POSE arm: index and gain constants, buffers MuJoCo fills, and robosuite's controller."""

    def __init__(self, model, data, controller: OperationalSpaceController, actuators: list[int]):
        self.controller = controller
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

    def observe(self, model, data) -> None:
        """The MuJoCo side of robosuite's controller update: the reference site's Jacobian, the mass matrix."""
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self.site)
        mujoco.mj_fullM(model, self._full_mass, self._qM)

    def hand_over(self, data) -> None:
        """Fill the controller's reference pose (all its set_goal reads) as its update() would, and mark it
        updated, so that robosuite's set_goal computes the goal without redoing the update."""
        c = self.controller
        np.copyto(c.ref_pos, self._site_xpos[self.site])
        np.copyto(c.ref_ori_mat, self._site_xmat[self.site].reshape(3, 3))
        c.new_update = False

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

    def aim(self) -> None:
        """This control step's goal in the world frame (the base is fixed, so it holds for every substep)."""
        c = self.controller
        self.desired_pos = c.origin_pos + np.dot(c.origin_ori, c.goal_pos)
        self.desired_ori = np.dot(c.origin_ori, c.goal_ori)

    def apply(self, gather: bool) -> None:
        """robosuite's OSC torques (uncoupled position and orientation, nullspace posture) into data.ctrl;
        `gather`: take the arm's state from MuJoCo's arrays first (else it is already in place)."""
        _osc_torques(
            gather, self._site_xpos, self._site_xmat, self.site, self._jacp, self._jacr, self._qpos, self._qvel,
            self._full_mass, self.dofs, self.qpos_index, self._centre_jacp, self._centre_jacr, self._qfrc_bias,
            self.ref_pos, self.ref_ori, self.ref_vel_pos, self.ref_vel_ori, self.J_full, self.J_pos, self.J_ori,
            self.joint_pos, self.joint_vel, self.mass, self.desired_pos, self.desired_ori, self.kp, self.kd,
            self.initial_joint, self.ctrl_low, self.ctrl_high, self.actuators, self._ctrl,
        )  # fmt: skip


class _Gripper:
    """A gripper under robosuite's GRIP controller: its command depends on the goal only."""

    def __init__(self, model, controller: SimpleGripController, actuators: list[int]):
        self.controller = controller
        self.actuators = np.array(actuators, dtype=int)
        self.ctrl_low = model.actuator_ctrlrange[actuators, 0]
        self.ctrl_high = model.actuator_ctrlrange[actuators, 1]

    def apply(self, data) -> None:
        command = self.controller.run_controller()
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

    def tick(self) -> bool:
        """One substep passed; True when the observables would take a new value now."""
        self.elapsed += self.timestep
        sample = not self.sampled and self.period >= self.elapsed
        if sample:
            self.sampled = True
        if self.elapsed >= self.period:
            sample = sample or not self.sampled
            self.elapsed %= self.period
            self.sampled = False
        return sample


def _observed_value(observable) -> np.ndarray:
    """What robosuite's Observable.update stores (noise, filter and delay are checked to be none)."""
    value = np.array(observable._sensor({}))
    return value[0] if len(value.shape) == 1 and value.shape[0] == 1 else value


def _check_env(env, observed: tuple[str, ...]) -> None:
    if len(env.robots) != 1 or not isinstance(env.robots[0], FixedBaseRobot):
        raise UnsupportedEnv("the lean step drives exactly one fixed-base robot")
    if type(env.robots[0].composite_controller) is not CompositeController:
        raise UnsupportedEnv("the lean step reproduces robosuite's BASIC composite controller only")
    for part, controller in env.robots[0].composite_controller.part_controllers.items():
        _check_controller(part, controller)
    if not env.lite_physics:
        raise UnsupportedEnv("the lean step reproduces lite_physics=True (mj_step1/mj_step2 substeps)")
    if env.has_renderer or env.viewer is not None:
        raise UnsupportedEnv("the lean step does not drive robosuite's viewer")
    for name in observed:
        observable = env._observables[name]
        plain = (observable._corrupter, observable._filter, observable._delayer) == (NO_CORRUPTION, NO_FILTER, NO_DELAY)
        if not (plain and observable.is_enabled()):
            raise UnsupportedEnv(f"observable {name} is disabled or has noise, a filter or a delay")


def _check_blas(nv: int, draws: int = 200) -> None:
    """The compiled substep takes in numba the matrix-vector products robosuite takes in numpy: numba calls
    scipy's BLAS, numpy its own. Both must give the same sums here, for the shapes and layouts the substep
    uses (the same kernels do; different kernels disagree on most random draws)."""
    rng = np.random.default_rng(0)
    for _ in range(draws):
        site_jacobian = rng.standard_normal((3, nv)) * 10.0 ** rng.uniform(-2, 2, (3, nv))
        velocity = rng.standard_normal(nv)
        inertia = np.asfortranarray(rng.standard_normal((3, 3)) * 10.0 ** rng.uniform(-2, 2, (3, 3)))
        force = rng.standard_normal(3)
        jacobian = rng.standard_normal((6, 6))
        wrench = rng.standard_normal(6) * 10.0 ** rng.uniform(-2, 2, 6)
        numpy_sums = (np.dot(site_jacobian, velocity), np.dot(inertia, force), np.dot(jacobian.T, wrench))
        compiled_sums = _compiled_products(site_jacobian, velocity, inertia, force, jacobian, wrench)
        if not all(np.array_equal(a, b) for a, b in zip(numpy_sums, compiled_sums, strict=True)):
            raise UnsupportedEnv("numba's BLAS and numpy's sum in different orders here: use robosuite's step")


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
            and c.lite_physics
        )
        if not plain:
            raise UnsupportedEnv(f"{part}: only fixed-impedance OSC_POSE deltas in the base frame are reproduced")
    elif isinstance(controller, SimpleGripController):
        if controller.interpolator is not None:
            raise UnsupportedEnv(f"{part}: an interpolated gripper is not reproduced")
    else:
        raise UnsupportedEnv(f"{part}: {type(controller).__name__} is not reproduced (OSC_POSE and GRIP only)")


# -- the compiled substep ------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _osc_torques(
    gather, site_xpos, site_xmat, site, jacp, jacr, qpos, qvel, full_mass, dofs, qpos_index,
    centre_jacp, centre_jacr, qfrc_bias,
    ref_pos, ref_ori, ref_vel_pos, ref_vel_ori, J_full, J_pos, J_ori, joint_pos, joint_vel, mass,
    desired_pos, desired_ori, kp, kd, initial_joint, low, high, actuators, ctrl,
):  # fmt: skip
    """robosuite's controller update when `gather` (its fancy-indexed copies, its site velocities), then its
    run_controller: PD force and torque on the pose error, the operational-space matrices, decoupled wrench,
    Jacobian transpose plus gravity compensation plus nullspace posture, clipped as robot.control clips."""
    if gather:
        for r in range(3):
            ref_pos[r] = site_xpos[site, r]
            for c in range(3):
                ref_ori[r, c] = site_xmat[site, 3 * r + c]
        for j in range(dofs.size):
            dof = dofs[j]
            for r in range(3):
                J_pos[r, j] = J_full[r, j] = jacp[r, dof]
                J_ori[r, j] = J_full[3 + r, j] = jacr[r, dof]
            joint_pos[j] = qpos[qpos_index[j]]
            joint_vel[j] = qvel[dof]
            for k in range(dofs.size):
                mass[j, k] = full_mass[dof, dofs[k]]
        ref_vel_pos[:] = np.dot(jacp, qvel)
        ref_vel_ori[:] = np.dot(jacr, qvel)
    base_vel_pos, base_vel_ori = np.dot(centre_jacp, qvel), np.dot(centre_jacr, qvel)
    ori_error = orientation_error(desired_ori, ref_ori)
    force, torque = np.empty(3), np.empty(3)
    for i in range(3):
        force[i] = (desired_pos[i] - ref_pos[i]) * kp[i] + -(ref_vel_pos[i] - base_vel_pos[i]) * kd[i]
        torque[i] = ori_error[i] * kp[3 + i] + -(ref_vel_ori[i] - base_vel_ori[i]) * kd[3 + i]
    _, lambda_pos, lambda_ori, nullspace = opspace_matrices(mass, J_full, J_pos, J_ori)
    wrench = np.concatenate((np.dot(lambda_pos, force), np.dot(lambda_ori, torque)))
    torques = np.dot(J_full.T, wrench)
    posture = nullspace_torques(mass, nullspace, initial_joint, joint_pos, joint_vel)
    for i in range(dofs.size):
        command = (torques[i] + qfrc_bias[dofs[i]]) + posture[i]
        if command < low[i]:  # np.clip, NaN kept
            command = low[i]
        elif command > high[i]:
            command = high[i]
        ctrl[actuators[i]] = command


@numba.njit(cache=True)
def _compiled_products(site_jacobian, velocity, inertia, force, jacobian, wrench):
    """The matrix-vector products of the substep, taken as it takes them (for `_check_blas`)."""
    return np.dot(site_jacobian, velocity), np.dot(inertia, force), np.dot(jacobian.T, wrench)
