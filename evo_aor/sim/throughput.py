"""Throughput measurements behind `python -m evo_aor.bench`: the control step alone (raw MuJoCo,
robosuite's step, the lean step on the same trajectories) and whole episodes on a pool of workers,
through the project's episode path and through a naive robosuite loop."""

from __future__ import annotations

import ast
import contextlib
import io
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from evo_aor.config import PHYSICS


@dataclass(frozen=True)
class PathResult:
    name: str
    wall_s: float
    episodes: int
    steps: int
    successes: int
    physics_ms: float  # per control step
    render_ms: float  # per render
    renders: int
    round_trip_ms: float  # the policy process's, per step

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.episodes / self.wall_s


def every_step_frames(source: str) -> str:
    """The same program, made to read a frame at every step (first line of Vision.__call__)."""
    tree = ast.parse(source)
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == "Vision":
            for method in node.body:
                if isinstance(method, ast.FunctionDef) and method.name == "__call__":
                    obs = method.args.args[1].arg
                    method.body.insert(0, ast.parse(f"{obs}.frame()").body[0])
    return ast.unparse(tree)


# -- our path ----------------------------------------------------------------------------------


def our_episode(source: str, seed: int, horizon: int | None, physics: str = "lean") -> dict:
    from evo_aor.sim.episode import run_episode
    from evo_aor.sim.episode_config import EpisodeConfig

    outcome = run_episode(source, "stack", seed, EpisodeConfig(horizon=horizon, record_trace=False, physics=physics))
    if outcome.failure_mode == "sandbox":  # no program ran: timing it would measure nothing
        raise RuntimeError(outcome.failure)
    return {
        "steps": outcome.steps,
        "success": outcome.success,
        "renders": outcome.renders,
        "physics_s": outcome.timing["physics_ms_per_step"] * outcome.steps / 1000,
        "render_s": outcome.timing["render_ms_per_render"] * outcome.renders / 1000,
        "round_trip_s": outcome.timing["policy_round_trip_ms_per_step"] * outcome.steps / 1000,
    }


def our_episode_robosuite_step(source: str, seed: int, horizon: int | None) -> dict:
    return our_episode(source, seed, horizon, physics="robosuite")


def _warm(_: int) -> int:
    from evo_aor.sim.episode import simulation_for
    from evo_aor.sim.tasks import get_task

    for physics in PHYSICS:
        simulation_for(get_task("stack"), physics=physics).reset(0)
    return os.getpid()


# -- the naive path ------------------------------------------------------------------------------


def naive_episode(source: str, seed: int, horizon: int | None) -> dict:
    """What a plain robosuite user would write: a fresh camera env per episode, RGB-D every step."""
    from evo_aor.sim._robosuite import load_composite_controller_config, robosuite

    with contextlib.redirect_stdout(io.StringIO()):  # robosuite's wrappers print gym warnings on import
        from robosuite.utils import camera_utils
    from evo_aor.sandbox.restricted import PrintSink, load_program
    from evo_aor.sim.camera import Camera
    from evo_aor.sim.observation import Observation
    from evo_aor.sim.tasks import get_task

    task = get_task("stack")
    horizon = horizon or task.default_horizon
    env = robosuite.make(
        "Stack",
        robots="UR5e",
        controller_configs=load_composite_controller_config(robot="UR5e"),
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        camera_names="agentview",
        camera_heights=256,
        camera_widths=256,
        camera_depths=True,
        hard_reset=True,
        ignore_done=True,
        horizon=horizon,
        seed=seed,
    )
    render_s = [0.0]

    def timed_render(*args, **kwargs):
        started = time.perf_counter()
        try:
            return type(env.sim).render(env.sim, *args, **kwargs)
        finally:
            render_s[0] += time.perf_counter() - started

    obs = env.reset()
    env.sim.render = timed_render  # after the reset: a hard reset builds a new sim
    K = camera_utils.get_camera_intrinsic_matrix(env.sim, "agentview", 256, 256)
    T = camera_utils.get_camera_extrinsic_matrix(env.sim, "agentview")
    camera = Camera("agentview", K, T, 256, 256)
    namespace = load_program(source, PrintSink())
    vision, controller = namespace["Vision"](), namespace["Controller"]()
    vision.reset(camera)
    controller.reset()
    held = steps = 0
    physics_s = 0.0
    for step in range(horizon):
        rgb = obs["agentview_image"][::-1].copy()
        depth = camera_utils.get_real_depth_map(env.sim, obs["agentview_depth"])[::-1, :, 0].astype(np.float32)
        observation = Observation(
            step,
            0.05,
            obs["robot0_eef_pos"],
            obs["robot0_eef_quat"],
            obs["robot0_gripper_qpos"],
            camera,
            lambda rgb=rgb, depth=depth: (rgb, depth),
        )
        try:
            action = np.clip(np.nan_to_num(np.asarray(controller.get_action(vision(observation)), float)), -1, 1)
        except Exception:
            action = np.zeros(7)
        started = time.perf_counter()
        obs, _, _, _ = env.step(action)
        physics_s += time.perf_counter() - started
        steps = step + 1
        held = held + 1 if env._check_success() else 0
        if held >= 5 or getattr(controller, "phase", "") == "done":
            break
    renders = steps + 1
    env.close()
    return {
        "steps": steps,
        "success": held >= 5,
        "renders": renders,
        "physics_s": physics_s - render_s[0],
        "render_s": render_s[0],
        "round_trip_s": 0.0,  # the program runs in this process
    }


# -- measurement -------------------------------------------------------------------------------------


def measure(
    name: str,
    function,
    source: str,
    seeds: list[int],
    horizon: int | None,
    workers: int,
    render_threads: int | None,
    warm: bool,
) -> PathResult:
    environment = dict(os.environ)
    if render_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(render_threads)
    try:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            if warm:
                list(pool.map(_warm, range(workers * 4)))  # each worker builds its env before the clock
            started = time.monotonic()
            results = list(pool.map(function, [source] * len(seeds), seeds, [horizon] * len(seeds)))
            wall = time.monotonic() - started
    finally:
        os.environ.clear()
        os.environ.update(environment)
    steps = sum(r["steps"] for r in results)
    renders = sum(r["renders"] for r in results)
    return PathResult(
        name=name,
        wall_s=wall,
        episodes=len(results),
        steps=steps,
        successes=sum(r["success"] for r in results),
        physics_ms=1000 * sum(r["physics_s"] for r in results) / max(steps, 1),
        render_ms=1000 * sum(r["render_s"] for r in results) / max(renders, 1),
        renders=renders,
        round_trip_ms=1000 * sum(r["round_trip_s"] for r in results) / max(steps, 1),
    )


@dataclass(frozen=True)
class StepTimes:
    """Milliseconds per control step of each way of stepping the same trajectories, and what they were."""

    raw_ms: float  # mujoco.mj_step x substeps, replaying robosuite's controls
    robosuite_ms: float  # env.step: physics, control, observables, reward
    lean_ms: float  # LeanStep.step: physics and control
    reward_ms: float  # robosuite's reward, asked after each lean step (as an episode does)
    lean_over_raw: float  # the median over rounds of the two's ratio within a round
    steps: int
    substeps: int
    same_trajectory: bool  # the raw replay and the lean step ended where robosuite's step did, bit for bit


def control_step_times(source: str, seeds: list[int], horizon: int | None, rounds: int) -> StepTimes:
    """The three ways of stepping, timed in turn on the program's own actions: the best of `rounds` for each,
    and the median ratio of lean to raw within a round."""
    import mujoco

    from evo_aor.sim.episode import run_episode, simulation_for
    from evo_aor.sim.episode_config import EpisodeConfig
    from evo_aor.sim.tasks import get_task

    task = get_task("stack")
    reference, lean = (simulation_for(task, physics=physics) for physics in ("robosuite", "lean"))
    actions: dict[int, list[np.ndarray]] = {}
    for seed in seeds:
        actions[seed] = []
        config = EpisodeConfig(horizon=horizon, record_trace=False, physics="robosuite")
        run_episode(source, task, seed, config, on_step=lambda view, seed=seed: actions[seed].append(view.action))
    controls, ends = _robosuite_controls(reference, actions)
    model, data = lean.env.sim.model._model, lean.env.sim.data._data

    def raw(seed: int) -> tuple[float, float]:
        ctrl = data.ctrl
        started = time.perf_counter()
        for control in controls[seed]:
            ctrl[:] = control
            mujoco.mj_step(model, data)
        return time.perf_counter() - started, 0.0

    def robosuite_steps(seed: int) -> tuple[float, float]:
        started = time.perf_counter()
        for action in actions[seed]:
            reference.step(action)
        return time.perf_counter() - started, 0.0

    def lean_steps(seed: int) -> tuple[float, float]:
        step, reward = lean.lean.step, lean.lean.reward
        stepping = rewarding = 0.0
        for action in actions[seed]:
            started = time.perf_counter()
            step(action)
            stepped = time.perf_counter()
            reward(action)
            stepping, rewarding = stepping + stepped - started, rewarding + time.perf_counter() - stepped
        return stepping, rewarding

    paths = {"raw": (lean, raw), "robosuite": (reference, robosuite_steps), "lean": (lean, lean_steps)}
    # The three take turns on every seed, so that a change in the machine's load hits all of them alike.
    totals = {name: np.zeros((rounds, 2)) for name in paths}
    same = True
    for round_ in range(rounds):
        for seed in seeds:
            for name, (sim, run) in paths.items():
                sim.reset(seed)
                totals[name][round_] += run(seed)
                same = same and np.array_equal(sim.state_vector(), ends[seed])
    steps = sum(len(a) for a in actions.values())
    best = {name: 1000 * total.min(axis=0) / steps for name, total in totals.items()}
    return StepTimes(
        raw_ms=best["raw"][0],
        robosuite_ms=best["robosuite"][0],
        lean_ms=best["lean"][0],
        reward_ms=best["lean"][1],
        lean_over_raw=float(np.median(totals["lean"][:, 0] / totals["raw"][:, 0])),
        steps=steps,
        substeps=lean.lean.substeps,
        same_trajectory=same,
    )


def _robosuite_controls(sim, actions: dict[int, list[np.ndarray]]) -> tuple[dict, dict]:
    """The control vector robosuite's step applied at every substep of each seed's actions (recorded at its
    mj_step2), and the state each seed ends in."""
    controls: dict[int, list[np.ndarray]] = {}
    ends: dict[int, np.ndarray] = {}
    mujoco_sim = sim.env.sim
    step2 = mujoco_sim.step2
    for seed, seed_actions in actions.items():
        recorded: list[np.ndarray] = []

        def recording_step2(recorded=recorded):
            recorded.append(mujoco_sim.data.ctrl.copy())
            step2()

        mujoco_sim.step2 = recording_step2  # this env only, for this pass only
        try:
            sim.reset(seed)
            for action in seed_actions:
                sim.step(action)
        finally:
            del mujoco_sim.step2
        controls[seed], ends[seed] = recorded, sim.state_vector()
    return controls, ends
