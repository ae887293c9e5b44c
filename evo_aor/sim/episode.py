"""One episode of one policy program on one seed: `run_episode(program, task, seed) -> EpisodeOutcome`.

The simulator lives in this process (one env per task per process, reused); the program runs in a
jailed policy process that gets proprioception each step and a frame only when it asks. The runner
clamps and cleans actions, enforces time limits, records the simulator's truth for diagnostics, and
optionally saves key frames (agentview plus a side view the policy never sees). An optional
`on_step` callback sees every step and may render any camera (videos of an episode use it).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from evo_aor.program import Program
from evo_aor.runs.rundir import key_frame_file_name, save_key_frames, seed_frames_dir
from evo_aor.sandbox.client import PolicyFailure, PolicyProcess
from evo_aor.sim.diagnostics import classify_failure, detect_oscillation
from evo_aor.sim.episode_config import EpisodeConfig, StepView
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import AGENT_CAMERA, SIDE_CAMERA, SimState, Simulation, Task, get_task
from evo_aor.sim.truth_record import TruthRecord, rounded_positions
from evo_aor.vision import gripper_yaw

DONE_PHASE = "done"
MAX_EVENT_FRAMES = 6


_SIMULATIONS: dict[tuple[str, int, str], Simulation] = {}


def simulation_for(task: Task, image_size: int = 256, physics: str = "lean") -> Simulation:
    """This process's env for `task` stepped by `physics`, built on first use and kept."""
    key = (task.name, image_size, physics)
    if key not in _SIMULATIONS:
        _SIMULATIONS[key] = Simulation(task, image_size, physics)
    return _SIMULATIONS[key]


@functools.lru_cache(maxsize=64)
def _program(source: str) -> Program:
    """A worker runs a program's episodes one after another: parse, validate and hash its source once."""
    return Program(source)


def run_episode(
    program: Program | str,
    task: Task | str,
    seed: int,
    config: EpisodeConfig = EpisodeConfig(),
    frames_dir: str | Path | None = None,
    on_step: Callable[[StepView], None] | None = None,
    keep_frames: bool = False,
) -> EpisodeOutcome:
    """Run `program` on `task` from `seed`; key frames are saved under `frames_dir` when given, or
    with `keep_frames` returned as PNG bytes in `outcome.frame_png` (a worker's way: the caller
    writes them with `rundir.save_key_frames`). `on_step` (if given) is called after every step."""
    program = program if isinstance(program, Program) else _program(program)
    task = get_task(task) if isinstance(task, str) else task
    runner = _EpisodeRunner(program, task, int(seed), config, keep_frames or frames_dir is not None, on_step)
    outcome = runner.run()
    if frames_dir is not None:
        save_key_frames(outcome, frames_dir)
    return outcome


class _EpisodeRunner:
    def __init__(
        self,
        program: Program,
        task: Task,
        seed: int,
        config: EpisodeConfig,
        keep_frames: bool,
        on_step: Callable[[StepView], None] | None = None,
    ):
        self.program, self.task, self.seed, self.config = program, task, seed, config
        self.on_step = on_step
        self.frames_dir = seed_frames_dir(Path(), seed) if keep_frames else None  # relative
        self.sim = simulation_for(task, config.image_size, config.physics)
        self.outcome = EpisodeOutcome(task=task.name, seed=seed, program_hash=program.code_hash, worker_pid=os.getpid())
        self.trace: list[dict] | None = [] if config.record_trace else None
        self._frame_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._eef_path: list[np.ndarray] = []
        self._policy_ms: list[float] = []
        self._gripper_commands = np.full(len(task.gripper_indices), -1.0)  # open, until the policy says otherwise
        self._physics_s = 0.0
        self._policy_wall_s = 0.0  # in policy.step, renders excluded
        self._render_s = 0.0
        self._startup_s = 0.0
        self._truth_s = 0.0
        self._event_frames = 0  # key frames saved for events, at most MAX_EVENT_FRAMES

    # -- the loop ----------------------------------------------------------------------------

    def run(self) -> EpisodeOutcome:
        started = time.monotonic()
        renders_before = self.sim.render_count
        proprio = self.sim.reset(self.seed)
        self.initial = self.sim.truth()
        self.outcome.initial_object_positions = rounded_positions(self.initial.object_positions)
        self.outcome.initial_object_yaws = {name: round(yaw, 4) for name, yaw in self.initial.object_yaws.items()}
        self.outcome.initial_state_digest = self.sim.state_digest()
        self.outcome.initial_gripper_yaw = round(gripper_yaw(proprio["eef_quat"]), 4)
        self.outcome.cameras = {name: self.sim.camera(name).to_dict() for name in (AGENT_CAMERA, SIDE_CAMERA)}
        self.truth_record = TruthRecord(self.task, self.initial)
        policy = PolicyProcess(self.config.limits)
        try:
            self._loop(policy, proprio, started)
        finally:
            policy.close()
            self.outcome.printed = policy.printed[:4000]
            self.outcome.jail = policy.jail_report
            self.outcome.weaker_sandbox = policy.weaker_layers()
        self._finish(renders_before, started)
        return self.outcome

    def _loop(self, policy: PolicyProcess, proprio: dict, started: float) -> None:
        outcome = self.outcome
        try:
            started_policy = time.monotonic()
            phase = policy.start(
                self.program.source,
                self.seed,
                self.outcome.cameras[AGENT_CAMERA],
                self.sim.control_period,
                self.task.action_size,
            )
            self._startup_s = time.monotonic() - started_policy
        except PolicyFailure as failure:
            outcome.failure, outcome.failure_mode, outcome.final_phase = str(failure), failure.kind, "?"
            return
        outcome.phase_log.append([0, phase])
        horizon = self.config.horizon_for(self.task)
        held = 0
        state = self.initial
        for step in range(horizon):
            self._frame_cache = {}
            try:
                policy_started, render_before = time.perf_counter(), self._render_s
                reply = policy.step(step, proprio, self._agent_frame)
                self._policy_wall_s += time.perf_counter() - policy_started - (self._render_s - render_before)
            except PolicyFailure as failure:
                outcome.failure, outcome.failure_mode = f"step {step}: {failure}", failure.kind
                break
            action = self._sanitise(reply)
            self._record_phase(step, reply, state)
            self._record_step(step, reply, action, proprio)
            physics_started = time.perf_counter()
            outcome.reward += self.sim.step(action)
            self._physics_s += time.perf_counter() - physics_started
            proprio = self.sim.proprioception()
            outcome.steps = step + 1
            truth_started = time.perf_counter()
            state = self.sim.truth()
            self._truth_s += time.perf_counter() - truth_started
            for why in self.truth_record.update(step, state):
                self._event_frame(step, reply.phase, why, state)
            if self.on_step is not None:
                self.on_step(StepView(step, reply.phase, reply.features, action, state.success, self._render_rgb))
            held = held + 1 if state.success else 0
            if held >= self.config.success_hold_steps:
                outcome.success = True
                break
            if self.sim.unstable():
                outcome.failure_mode = "unstable_physics"
                outcome.failure = f"step {step}: MuJoCo found NaN or inf in the physics and reset the simulation"
                break
            if state.termination is not None and not state.success:
                outcome.failure_mode, reason = state.termination
                outcome.failure = f"step {step}: {reason}"
                break
            if reply.phase == DONE_PHASE:
                outcome.success = state.success
                if not state.success:
                    outcome.failure = f"controller reported 'done' at step {step} without success"
                break
            if time.monotonic() - started > self.config.wall_limit_s:
                outcome.failure = f"episode exceeded its {self.config.wall_limit_s:g} s wall limit at step {step}"
                outcome.failure_mode = "timeout"
                break
        else:
            outcome.success = state.success
        outcome.final_phase = outcome.phase_log[-1][1] if outcome.phase_log else "?"

    # -- per step ----------------------------------------------------------------------------

    def _agent_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The policy's frame for this step: rendered once, RGB and depth from one pass."""
        if AGENT_CAMERA not in self._frame_cache:
            render_started = time.perf_counter()
            self._frame_cache[AGENT_CAMERA] = self.sim.render(AGENT_CAMERA)
            self._render_s += time.perf_counter() - render_started
        return self._frame_cache[AGENT_CAMERA]

    def _render_rgb(self, camera: str) -> np.ndarray:
        return self.sim.render(camera)[0]

    def _sanitise(self, reply) -> np.ndarray:
        """Clamp to the action space, zero non-finite values; a failed step holds still."""
        outcome = self.outcome
        if reply.error is not None:
            outcome.exceptions += 1
            if outcome.first_exception is None:
                outcome.first_exception = reply.error
                outcome.first_traceback = reply.traceback
            action = np.zeros(self.task.action_size)
            action[list(self.task.gripper_indices)] = self._gripper_commands  # a safe stop must not drop what it holds
            return action
        action = reply.action.copy()
        finite = np.isfinite(action)
        if not finite.all():
            outcome.nonfinite_actions += 1
            action[~finite] = 0.0
        clipped = np.clip(action, self.sim.action_low, self.sim.action_high)
        if not np.array_equal(clipped, action):
            outcome.clamped_actions += 1
        self._gripper_commands = clipped[list(self.task.gripper_indices)]
        return clipped

    def _record_phase(self, step: int, reply, state: SimState) -> None:
        if reply.phase != self.outcome.phase_log[-1][1]:
            self.outcome.phase_log.append([step, reply.phase])
            self._perception_error(step, reply.phase, reply.features, state)
            self._key_frame(step, reply.phase, "phase", reply.features, state)
        elif step == 0:
            self._perception_error(step, reply.phase, reply.features, state)
            self._key_frame(step, reply.phase, "start", reply.features, state)
        elif step % self.config.frame_every == 0:
            self._key_frame(step, reply.phase, "interval", reply.features, state)

    def _record_step(self, step: int, reply, action: np.ndarray, proprio: dict) -> None:
        self._policy_ms.append(reply.policy_ms)
        if reply.policy_ms > self.config.limits.step_budget_ms:
            self.outcome.budget_overruns += 1
        self._eef_path.append(np.asarray(proprio["eef_pos"], dtype=float))
        if self.trace is not None:
            self.trace.append(
                {
                    "step": step,
                    "phase": reply.phase,
                    "action": [round(float(a), 5) for a in action],
                    "eef": [round(float(v), 5) for v in proprio["eef_pos"]],
                    "gripper": round(float(proprio["gripper_qpos"][0]), 4) if self.task.has_gripper else None,
                    "features": reply.features,
                    "error": reply.error,
                }
            )

    def _perception_error(self, step: int, phase: str, features: dict | None, state: SimState) -> None:
        errors, detected = {}, {}
        for name, true_pos in state.object_positions.items():
            estimate = _position(features, f"{name}_pos")
            detected[name] = bool((features or {}).get(f"{name}_detected", estimate is not None))
            errors[name] = None if estimate is None else round(float(np.linalg.norm(estimate - true_pos)), 4)
        self.outcome.perception_error.append({"step": step, "phase": phase, "error_m": errors, "detected": detected})

    def _key_frame(self, step: int, phase: str, why: str, features: dict | None, state: SimState) -> None:
        if self.frames_dir is None:
            return
        files = {}
        for camera in (AGENT_CAMERA, SIDE_CAMERA):
            rgb = self._agent_frame()[0] if camera == AGENT_CAMERA else self.sim.render(camera)[0]
            relative = str(self.frames_dir / key_frame_file_name(step, why, phase, camera))
            encoded, png = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
            if encoded:
                self.outcome.frame_png[relative] = png.tobytes()
                files[camera] = relative
        estimated = {name: _position(features, f"{name}_pos") for name in state.object_positions}
        self.outcome.key_frames.append(
            {
                "step": step,
                "phase": phase,
                "why": why,
                "files": files,
                "estimated": {k: None if v is None else v.tolist() for k, v in estimated.items()},
                "true": rounded_positions(state.object_positions),
                "eef": state.eef_pos.tolist(),
            }
        )

    def _event_frame(self, step: int, phase: str, why: str, state: SimState) -> None:
        """A key frame of the state after `step`, where the simulator saw something happen (a first
        touch of an object that must not move, a grasp, a drop); a few per episode at most."""
        if self.frames_dir is None or self._event_frames >= MAX_EVENT_FRAMES:
            return
        self._event_frames += 1
        self._frame_cache = {}  # the frame of this step shows the state before it
        self._key_frame(step + 1, phase, why, None, state)

    def _finish(self, renders_before: int, started: float) -> None:
        outcome = self.outcome
        record = self.truth_record
        final = record.final
        outcome.best_staged_reward = round(record.best_staged, 4)
        outcome.final_staged_reward = round(final.staged_reward, 4)
        outcome.min_eef_target_dist = None if outcome.steps == 0 else round(record.min_dist, 4)
        outcome.oscillation = detect_oscillation(np.array(self._eef_path))
        times = np.array([t for t in self._policy_ms if np.isfinite(t)])
        if len(times):
            outcome.policy_ms = {
                "mean": round(float(times.mean()), 3),
                "p95": round(float(np.percentile(times, 95)), 3),
                "max": round(float(times.max()), 3),
            }
        outcome.diagnostics = record.diagnostics()
        if self.frames_dir is not None and outcome.steps > 0:
            self._frame_cache = {}
            self._key_frame(outcome.steps, outcome.final_phase, "last", None, final)
        outcome.renders = self.sim.render_count - renders_before
        outcome.timing = {
            "physics_ms_per_step": round(1000 * self._physics_s / max(outcome.steps, 1), 3),
            "render_ms_per_render": round(1000 * self._render_s / max(outcome.renders, 1), 3),
            "diagnostics_ms_per_step": round(1000 * self._truth_s / max(outcome.steps, 1), 3),
            "policy_startup_s": round(self._startup_s, 3),
            # What a step costs beyond the policy's own time: pipes, JSON, the policy process's bookkeeping.
            "policy_round_trip_ms_per_step": round(
                (1000 * self._policy_wall_s - sum(t for t in self._policy_ms if np.isfinite(t)))
                / max(outcome.steps, 1),
                3,
            ),
        }
        outcome.trace = self.trace
        if outcome.success:
            outcome.failure = outcome.failure_mode = None
        else:
            outcome.failure_mode = outcome.failure_mode or classify_failure(outcome, self.task)
            if outcome.failure is None:
                outcome.failure = _horizon_failure(outcome)
        outcome.wall_s = round(time.monotonic() - started, 3)


def _horizon_failure(outcome: EpisodeOutcome) -> str:
    return (
        f"no success after {outcome.steps} steps; ended in phase {outcome.final_phase!r} "
        f"({outcome.failure_mode}; best staged reward {outcome.best_staged_reward:.2f})"
    )


def _position(features: dict | None, key: str) -> np.ndarray | None:
    value = (features or {}).get(key)
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    return array[:3] if array.size >= 3 and np.isfinite(array[:3]).all() else None
