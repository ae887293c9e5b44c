"""Episode throughput: our episode path against a naive robosuite loop. `python -m evo_aor.bench`.

First the control step alone, in this process: ms per control step of raw `mujoco.mj_step` x substeps,
robosuite's `env.step` and the lean step, all three on the same trajectories (the program's own actions
on the seeds; the raw loop replays the controls robosuite's step applied at every substep), best of
`--rounds` (each round runs the three in turn on every seed); the line `physics_over_floor <ratio>`, the
median over rounds of lean over raw, says how close the lean step is to MuJoCo alone.

Then episodes, the same Stack program on the same seeds with two workers busy:
- ours: one env per worker reused (hard_reset=False), frames rendered only when the program reads
  them (one pass for RGB and depth, reflections off, offsamples 0), the program in its jailed process,
  stepped by the lean step and, for comparison, by robosuite's env.step;
- naive: a fresh env per episode, hard_reset=True, `use_camera_obs=True` RGB-D every step, depth
  converted with robosuite's helper, the program run in-process.
It also runs the program made to read a frame at every step through our path, which separates the
render path's own gain from lazy rendering, and reports the policy process's round trip per step (pipes,
JSON, the process's own bookkeeping; the program's time excluded). The last line is
`speedup <naive time / our time>`.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evo_aor.cli import UsageError, run_cli
from evo_aor.config import PHYSICS
from evo_aor.seeds import parse_seeds

DEFAULT_PROGRAM = Path(__file__).resolve().parents[1] / "islands" / "stack" / "yaw_aligned.py"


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


def _our_episode(source: str, seed: int, horizon: int | None, physics: str = "lean") -> dict:
    from evo_aor.sim.episode import EpisodeConfig, run_episode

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


def _our_episode_robosuite_step(source: str, seed: int, horizon: int | None) -> dict:
    return _our_episode(source, seed, horizon, physics="robosuite")


def _warm(_: int) -> int:
    from evo_aor.sim.episode import simulation_for
    from evo_aor.sim.tasks import get_task

    for physics in PHYSICS:
        simulation_for(get_task("stack"), physics=physics).reset(0)
    return os.getpid()


# -- the naive path ------------------------------------------------------------------------------


def _naive_episode(source: str, seed: int, horizon: int | None) -> dict:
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

    from evo_aor.sim.episode import EpisodeConfig, run_episode, simulation_for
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


def report(result: PathResult) -> str:
    return (
        f"{result.name:<34} {result.wall_s:7.1f} s  {result.episodes_per_minute:6.2f} episodes/min  "
        f"{result.steps:6d} steps  {result.successes}/{result.episodes} ok  physics {result.physics_ms:5.2f} ms/step  "
        f"render {result.render_ms:5.1f} ms x {result.renders}"
    )


def report_steps(times: StepTimes) -> list[str]:
    return [
        f"control step (Stack, the program's own actions, {times.steps} steps; best of the rounds):",
        f"  raw mj_step x {times.substeps:<3}   {times.raw_ms:6.2f} ms",
        f"  robosuite env.step   {times.robosuite_ms:6.2f} ms  {times.robosuite_ms / times.raw_ms:5.2f}x raw",
        f"  lean step            {times.lean_ms:6.2f} ms  {times.lean_ms / times.raw_ms:5.2f}x raw",
        f"  then robosuite's reward, as an episode asks it: {times.reward_ms:.2f} ms",
        f"  same trajectory on all three: {'yes' if times.same_trajectory else 'NO'}",
        "lean over raw, the median of the rounds' ratios:",
        f"physics_over_floor {times.lean_over_raw:.2f}",
        f"robosuite_over_lean {times.robosuite_ms / times.lean_ms:.2f}",
    ]


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m evo_aor.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--program", default=str(DEFAULT_PROGRAM), help="a Stack program (default: the best seed)")
    parser.add_argument("--seeds", default="0:8")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=None)
    parser.add_argument("--render-threads", default="auto", help="LP_NUM_THREADS per worker: auto, default or N")
    parser.add_argument("--rounds", type=int, default=5, help="rounds of the control-step timing")
    return parser


def main(argv: list[str] | None = None) -> int:
    from evo_aor.program import Program

    args = _parser().parse_args(argv)
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.rounds < 1:
        raise UsageError(f"--rounds must be at least 1, got {args.rounds}")
    render_threads = _render_threads_setting(args.render_threads)
    seeds = parse_seeds(args.seeds)
    source = Program.from_file(args.program).source
    print(f"program {args.program}, seeds {args.seeds}, {args.workers} workers (all busy); {_load()}", flush=True)
    # In a process of its own: MuJoCo's renderer in this one would be inherited, broken, by forked workers.
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        times = pool.submit(control_step_times, source, seeds, args.horizon, args.rounds).result()
    for line in report_steps(times):
        print(line, flush=True)
    print(f"after the control-step timing: {_load()}", flush=True)
    threads = _choose_render_threads(args, source, seeds) if render_threads == "auto" else render_threads

    def run(name: str, function, program: str, warm: bool = True, render_threads: int | None = threads):
        result = measure(name, function, program, seeds, args.horizon, args.workers, render_threads, warm)
        print(report(result), flush=True)
        return result

    ours = run("ours (lazy frames)", _our_episode, source)
    before = run("ours (lazy frames, robosuite step)", _our_episode_robosuite_step, source)
    every = run("ours (a frame every step)", _our_episode, every_step_frames(source))
    naive = run("naive robosuite loop", _naive_episode, source, warm=False, render_threads=None)
    step_wall_ms = 1000 * ours.wall_s * args.workers / max(ours.steps, 1)
    print(
        f"policy round trip {ours.round_trip_ms:.3f} ms per step: {100 * ours.round_trip_ms / step_wall_ms:.1f}% "
        f"of an episode step with lazy frames ({step_wall_ms:.2f} ms of worker time)"
    )
    print(f"lazy frames, lean step over robosuite's: {ours.episodes_per_minute / before.episodes_per_minute:.2f}x")
    print(f"speedup with a frame every step (render path alone) {naive.wall_s / every.wall_s:.2f}")
    print(f"speedup {naive.wall_s / ours.wall_s:.2f}")
    print(f"finished: {_load()}")
    return 0


def _render_threads_setting(value: str) -> int | str | None:
    """--render-threads as "auto", None (Mesa's default) or a thread count; checked before anything runs."""
    if value in ("auto", "default"):
        return None if value == "default" else value
    try:
        return int(value)
    except ValueError:
        raise UsageError(f"--render-threads must be auto, default or a number, got {value}") from None


def _choose_render_threads(args, source: str, seeds: list[int]) -> int | None:
    """LP_NUM_THREADS per worker, picked by measuring the every-step variant on a few seeds."""
    probe = seeds[: max(2, args.workers)]
    timings = {}
    for threads in (1, 2, None):
        result = measure("probe", _our_episode, every_step_frames(source), probe, 150, args.workers, threads, True)
        timings[threads] = result.render_ms
        print(
            f"LP_NUM_THREADS={threads or 'default'}: render {result.render_ms:.1f} ms with {args.workers} workers busy",
            flush=True,
        )
    best = min(timings, key=timings.get)
    print(f"using LP_NUM_THREADS={best or 'default'}", flush=True)
    return best


if __name__ == "__main__":
    sys.exit(run_cli(main))
