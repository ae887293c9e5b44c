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
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from evo_aor.cli import UsageError, run_cli
from evo_aor.seeds import parse_seeds
from evo_aor.sim.throughput import (
    PathResult,
    StepTimes,
    control_step_times,
    every_step_frames,
    measure,
    naive_episode,
    our_episode,
    our_episode_robosuite_step,
)

DEFAULT_PROGRAM = Path(__file__).resolve().parents[1] / "islands" / "stack" / "yaw_aligned.py"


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

    ours = run("ours (lazy frames)", our_episode, source)
    before = run("ours (lazy frames, robosuite step)", our_episode_robosuite_step, source)
    every = run("ours (a frame every step)", our_episode, every_step_frames(source))
    naive = run("naive robosuite loop", naive_episode, source, warm=False, render_threads=None)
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
        result = measure("probe", our_episode, every_step_frames(source), probe, 150, args.workers, threads, True)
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
