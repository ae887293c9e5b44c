"""Score a policy program over seeded episodes: `evaluate(...)` and `python -m evo_aor.evaluate`.

    python -m evo_aor.evaluate PROGRAM.py --task stack --seeds 0:20 --workers 2 [--json OUT.json]
                               [--frames DIR] [--horizon N] [--physics lean|robosuite]
                               [--allow-weaker-sandbox LAYER[,LAYER]]

A program is validated, then started and stepped once (the smoke test) before any episode runs;
a program that fails either is rejected with a one-line reason. The smoke test's policy process
must show every sandbox layer on: each missing one is a line on stderr, and the evaluation is refused
(exit code 2) unless `--allow-weaker-sandbox` names it; accepted, it is in the table, the JSON and
every outcome.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from evo_aor.cli import UsageError, run_cli
from evo_aor.config import PHYSICS
from evo_aor.evolution.scoring import Score, SeedResult
from evo_aor.program import Program
from evo_aor.sandbox.client import PolicyLimits
from evo_aor.sandbox.layers import FLAG, LAYERS, check_reports, parse_layers, weaker_text
from evo_aor.seeds import parse_seeds
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import TASKS, get_task
from evo_aor.sim.tasks.base import physics_note
from evo_aor.workers.pool import Backend, EpisodeJob, frames_path, run_jobs

POLICY_FAILURES = ("rejected", "crash", "timeout", "protocol")
SANDBOX_FAILURE = "sandbox"  # a layer of the jail is missing and was not accepted: no program ran


class ProgramRejected(ValueError):
    """The program failed its smoke test (start-up or first step); str is one line."""


@dataclass
class Evaluation:
    """Outcomes of one program on a list of seeds, with the success rate and its 95% interval."""

    task: str
    program_hash: str
    outcomes: list[EpisodeOutcome] = field(default_factory=list)
    weaker_sandbox: dict[str, str] = field(default_factory=dict)  # layers accepted as missing, as found

    @property
    def n(self) -> int:
        return len(self.outcomes)

    @property
    def score(self) -> Score:
        """Successes, rate and Wilson interval, as the search scores a program."""
        return Score.of(SeedResult.of(o) for o in self.outcomes)

    def to_dict(self) -> dict:
        score = self.score
        low, high = score.interval
        return {
            "task": self.task,
            "program_hash": self.program_hash,
            "success_rate": score.rate,
            "successes": score.successes,
            "n": self.n,
            "ci_low": low,
            "ci_high": high,
            "weaker_sandbox": self.weaker_sandbox,
            "episodes": [_episode_row(o) | {"outcome": o.to_dict()} for o in self.outcomes],
        }


def smoke_test(program: Program, task: str, seed: int, config: EpisodeConfig, backend: Backend) -> dict[str, str]:
    """Start the program and run one step in a worker; returns the sandbox layers its policy process
    went without by the config's choice. Raises SandboxRefused when one is missing that was not
    accepted, ProgramRejected (with the reason) when the program fails."""
    job = EpisodeJob(program.source, task, seed, replace(config, horizon=1, record_trace=False))
    (outcome,) = run_jobs([job], backend)
    # An empty report: the process died before it jailed itself, which the failure below says.
    weaker = check_reports({"the worker": outcome.jail}, config.limits.weaker_sandbox) if outcome.jail else {}
    if outcome.failure_mode in POLICY_FAILURES:
        raise ProgramRejected(outcome.failure)
    if outcome.exceptions:
        raise ProgramRejected(f"first step raised {outcome.first_exception}")
    return weaker


def evaluate(
    program: Program | str,
    task: str,
    seeds: Sequence[int],
    workers: int = 2,
    config: EpisodeConfig = EpisodeConfig(),
    frames_dir: str | Path | None = None,
    backend: Backend | None = None,
    on_outcome: Callable[[EpisodeOutcome], None] | None = None,
    smoke: bool = True,
) -> Evaluation:
    """Run `program` on every seed (joblib workers, loky by default) and score it."""
    program = program if isinstance(program, Program) else Program(program)
    task_name = get_task(task).name
    backend = backend or Backend(workers=workers)
    weaker = smoke_test(program, task_name, seeds[0], config, backend) if smoke else {}
    jobs = [EpisodeJob(program.source, task_name, int(s), config, frames_path(frames_dir)) for s in seeds]
    evaluation = Evaluation(task_name, program.code_hash, weaker_sandbox=weaker)
    for outcome in run_jobs(jobs, backend):
        if outcome.failure_mode == SANDBOX_FAILURE:  # a worker without a layer the smoke test had
            check_reports({f"worker {outcome.worker_pid}": outcome.jail}, config.limits.weaker_sandbox)
        evaluation.weaker_sandbox.update(outcome.weaker_sandbox)
        evaluation.outcomes.append(outcome)
        if on_outcome is not None:
            on_outcome(outcome)
    evaluation.outcomes.sort(key=lambda o: o.seed)
    return evaluation


def _episode_row(outcome: EpisodeOutcome) -> dict:
    return {
        "seed": outcome.seed,
        "success": outcome.success,
        "steps": outcome.steps,
        "failure": outcome.failure,
        "failure_mode": outcome.failure_mode,
        "final_phase": outcome.final_phase,
        "best_staged_reward": outcome.best_staged_reward,
        "min_eef_target_dist": outcome.min_eef_target_dist,
    }


def format_table(evaluation: Evaluation) -> str:
    lines = [f"{'seed':>10}  {'ok':>3}  {'steps':>5}  {'phase':<12}  {'staged':>6}  failure"]
    for o in evaluation.outcomes:
        lines.append(
            f"{o.seed:>10}  {'yes' if o.success else 'no':>3}  {o.steps:>5}  {o.final_phase[:12]:<12}  "
            f"{o.best_staged_reward:>6.2f}  {o.failure or ''}"
        )
    score = evaluation.score
    low, high = score.interval
    lines.append(f"success {score.successes}/{score.n} = {score.rate:.0%} (95% Wilson interval {low:.0%}-{high:.0%})")
    if evaluation.weaker_sandbox:
        lines.append(f"sandbox: {weaker_text(evaluation.weaker_sandbox)} ({FLAG})")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m evo_aor.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("program", help="policy program file (.py)")
    parser.add_argument("--task", required=True, help=", ".join(TASKS))
    parser.add_argument("--seeds", default="0:10", help="A:B (seeds A to B-1), A,B,C or N (default 0:10)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=None, help="control steps (default: the task's)")
    parser.add_argument("--json", dest="json_out", help="write the results as JSON here")
    parser.add_argument("--frames", help="save key frames (PNG) under this directory")
    parser.add_argument(
        "--physics",
        default="lean",
        help="lean: the lean control step (default); robosuite: robosuite's own env.step, the reference",
    )
    parser.add_argument(
        FLAG,
        dest="allow_weaker_sandbox",
        metavar="LAYER[,LAYER]",
        help=f"run even though these sandbox layers are missing ({', '.join(LAYERS)}); default: none",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    args = _parser().parse_args(argv)
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.horizon is not None and args.horizon < 1:
        raise UsageError(f"--horizon must be at least 1, got {args.horizon}")
    if args.physics not in PHYSICS:
        raise UsageError(f"unknown physics {args.physics!r} (known: {', '.join(PHYSICS)})")
    task = get_task(args.task).name
    if note := physics_note(get_task(task), args.physics):
        print(note, file=sys.stderr)
    seeds = parse_seeds(args.seeds)
    try:
        weaker = parse_layers(args.allow_weaker_sandbox)
    except ValueError as error:
        raise UsageError(f"{FLAG}: {error}") from None
    program = Program.from_file(args.program)
    config = EpisodeConfig(
        horizon=args.horizon, record_trace=False, physics=args.physics, limits=PolicyLimits(weaker_sandbox=weaker)
    )
    backend = Backend(workers=args.workers)
    try:  # before the progress bar: its sandbox lines and its rejection stand on their own lines
        accepted = smoke_test(program, task, seeds[0], config, backend)
    except ProgramRejected as rejection:
        raise UsageError(f"program rejected: {rejection}") from None
    with tqdm(total=len(seeds), desc=f"{program.name} on {task}", unit="episode", file=sys.stderr) as bar:
        successes: list[bool] = []

        def on_outcome(outcome: EpisodeOutcome) -> None:
            successes.append(outcome.success)
            bar.update(1)
            bar.set_postfix_str(f"{sum(successes)}/{len(successes)} ok")

        evaluation = evaluate(
            program,
            task,
            seeds,
            config=config,
            frames_dir=args.frames,
            backend=backend,
            on_outcome=on_outcome,
            smoke=False,
        )
    evaluation.weaker_sandbox = accepted | evaluation.weaker_sandbox
    print(format_table(evaluation))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(evaluation.to_dict(), indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
