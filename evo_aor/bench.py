"""Episode throughput: our episode path against a naive robosuite loop. `python -m evo_aor.bench`.

Both drive the same Stack program on the same seeds with two workers busy:
- ours: one env per worker reused (hard_reset=False), frames rendered only when the program reads
  them (one pass for RGB and depth, reflections off, offsamples 0), the program in its jailed process;
- naive: a fresh env per episode, hard_reset=True, `use_camera_obs=True` RGB-D every step, depth
  converted with robosuite's helper, the program run in-process.
It also runs the program made to read a frame at every step through our path, which separates the
render path's own gain from lazy rendering. The last line is `speedup <naive time / our time>`.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import io
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evo_aor.cli import UsageError, run_cli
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


def _our_episode(source: str, seed: int, horizon: int | None) -> dict:
    from evo_aor.episode import EpisodeConfig, run_episode

    outcome = run_episode(source, "stack", seed, EpisodeConfig(horizon=horizon, record_trace=False))
    if outcome.failure_mode == "sandbox":  # no program ran: timing it would measure nothing
        raise RuntimeError(outcome.failure)
    return {
        "steps": outcome.steps,
        "success": outcome.success,
        "renders": outcome.renders,
        "physics_s": outcome.timing["physics_ms_per_step"] * outcome.steps / 1000,
        "render_s": outcome.timing["render_ms_per_render"] * outcome.renders / 1000,
    }


def _warm(_: int) -> int:
    from evo_aor.episode import simulation_for
    from evo_aor.tasks import get_task

    simulation_for(get_task("stack")).reset(0)
    return os.getpid()


# -- the naive path ------------------------------------------------------------------------------


def _naive_episode(source: str, seed: int, horizon: int | None) -> dict:
    """What a plain robosuite user would write: a fresh camera env per episode, RGB-D every step."""
    from evo_aor._robosuite import load_composite_controller_config, robosuite

    with contextlib.redirect_stdout(io.StringIO()):  # robosuite's wrappers print gym warnings on import
        from robosuite.utils import camera_utils
    from evo_aor.camera import Camera
    from evo_aor.observation import Observation
    from evo_aor.sandbox.restricted import PrintSink, load_program
    from evo_aor.tasks import get_task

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
    )


def mj_step_floor(repeats: int = 400) -> float:
    """Milliseconds per control step of raw mujoco.mj_step x 25 on the Stack model, no robosuite."""
    import mujoco

    from evo_aor.episode import simulation_for
    from evo_aor.tasks import get_task

    sim = simulation_for(get_task("stack"))
    sim.reset(0)
    model, data = sim.env.sim.model._model, sim.env.sim.data._data
    substeps = int(sim.env.control_timestep / sim.env.model_timestep)
    started = time.perf_counter()
    for _ in range(repeats):
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    return 1000 * (time.perf_counter() - started) / repeats


def report(result: PathResult) -> str:
    return (
        f"{result.name:<26} {result.wall_s:7.1f} s  {result.episodes_per_minute:6.2f} episodes/min  "
        f"{result.steps:6d} steps  {result.successes}/{result.episodes} ok  physics {result.physics_ms:5.1f} ms/step  "
        f"render {result.render_ms:5.1f} ms x {result.renders}"
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m evo_aor.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--program", default=str(DEFAULT_PROGRAM), help="a Stack program (default: the best seed)")
    parser.add_argument("--seeds", default="0:8")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=None)
    parser.add_argument("--render-threads", default="auto", help="LP_NUM_THREADS per worker: auto, default or N")
    return parser


def main(argv: list[str] | None = None) -> int:
    from evo_aor.program import Program

    args = _parser().parse_args(argv)
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    seeds = parse_seeds(args.seeds)
    source = Program.from_file(args.program).source
    print(f"program {args.program}, seeds {args.seeds}, {args.workers} workers (all busy)", flush=True)
    threads = _choose_render_threads(args, source, seeds)
    ours = measure("ours (lazy frames)", _our_episode, source, seeds, args.horizon, args.workers, threads, warm=True)
    print(report(ours), flush=True)
    every = measure(
        "ours (a frame every step)",
        _our_episode,
        every_step_frames(source),
        seeds,
        args.horizon,
        args.workers,
        threads,
        warm=True,
    )
    print(report(every), flush=True)
    naive = measure("naive robosuite loop", _naive_episode, source, seeds, args.horizon, args.workers, None, warm=False)
    print(report(naive), flush=True)
    print(f"mj_step floor: {mj_step_floor():.2f} ms per control step (25 substeps, no robosuite)")
    print(f"speedup with a frame every step (render path alone) {naive.wall_s / every.wall_s:.2f}")
    print(f"speedup {naive.wall_s / ours.wall_s:.2f}")
    return 0


def _choose_render_threads(args, source: str, seeds: list[int]) -> int | None:
    """LP_NUM_THREADS per worker, picked by measuring the every-step variant on a few seeds."""
    if args.render_threads == "default":
        return None
    if args.render_threads != "auto":
        try:
            return int(args.render_threads)
        except ValueError:
            raise UsageError(f"--render-threads must be auto, default or a number, got {args.render_threads}") from None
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
