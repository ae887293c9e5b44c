"""Single lineage against islands, at equal budgets: `python -m evo_aor.ablate TASK`.

    python -m evo_aor.ablate stack --arms single,islands --repeats 3 --budget 40 [--target 0.8]
        [--mutator tune] [--out results/ablation-<id>] [any search flag: --islands 4, --search-seeds 16...]

Each arm runs every repeat as a normal search (its own run directory `<arm>-r<k>` inside the
ablation directory) with the same settings and budget; repeat k of every arm uses the run seed
`--seed + k`, so the arms share seed splits repeat by repeat and the repeats differ. Arms: `single`
is the paper's AOR loop (`--single-lineage`), `islands` the island model. Running the same command
again with `--out` on an existing ablation resumes it: finished arm-repeats are skipped, an
interrupted one is resumed. At the end it prints per arm the mean final held-out success of the best
program with a 95% interval, and the median number of candidates the runs needed to reach `--target`
(confirmed success of the run's best).
"""

from __future__ import annotations

import json
import math
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import pandas as pd
import tomli_w

from evo_aor import analysis
from evo_aor.cli import ArgumentParser, UsageError, run_cli
from evo_aor.config import SearchConfig, make_config
from evo_aor.paths import seed_program_files
from evo_aor.program import Program
from evo_aor.rundir import DATABASE_FILE
from evo_aor.search import add_config_flags, config_from_args
from evo_aor.search import run as run_search
from evo_aor.tasks import TASKS, get_task

ARMS = {"single": True, "islands": False}  # arm -> single_lineage
DEFAULT_TARGET = 0.8


@dataclass(frozen=True)
class ArmRepeat:
    """One search of the ablation: an arm, a repeat index, its config and its run directory."""

    arm: str
    repeat: int
    config: SearchConfig
    path: Path

    @property
    def finished(self) -> bool:
        return (self.path / analysis.ARM_RUN_DONE).is_file()


def new_ablation_id(base: SearchConfig) -> str:
    return f"{base.task}-{base.mutator}-{time.strftime('%Y%m%d-%H%M%S')}"


def plan(base: SearchConfig, arms: list[str], repeats: int, out: Path) -> list[ArmRepeat]:
    """Every arm-repeat, repeat-major so that an interrupted ablation has comparable arms so far."""
    return [
        ArmRepeat(arm, k, replace(base, seed=base.seed + k, single_lineage=ARMS[arm]), out / f"{arm}-r{k}")
        for k in range(repeats)
        for arm in arms
    ]


def prepare(out: Path, base: SearchConfig, arms: list[str], repeats: int, target: float) -> None:
    """Create the ablation directory, or check that an existing one was made with the same settings."""
    manifest = out / analysis.ABLATION_MANIFEST
    if manifest.is_file():
        recorded = tomllib.loads(manifest.read_text()).get("search", {})
        differing = base.differences(make_config(**recorded), ignore=("single_lineage",))
        if differing:
            raise UsageError(f"{out} was made with other settings ({', '.join(differing)} differ)")
    elif out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} exists and is not an ablation directory")
    out.mkdir(parents=True, exist_ok=True)
    search = {k: v for k, v in asdict(replace(base, single_lineage=False)).items() if v is not None}
    data = {"task": base.task, "arms": arms, "repeats": repeats, "target": target, "search": search}
    manifest.write_text(tomli_w.dumps(data))


def run_arm(item: ArmRepeat, quiet: bool = True) -> str:
    """Run (or resume, or skip) one arm-repeat; returns what happened, in a few words."""
    if item.finished:
        return "finished earlier, skipped"
    resume = item.path if (item.path / DATABASE_FILE).is_file() else None
    summary = run_search(item.config, out=None if resume else item.path, resume=resume, quiet=quiet)
    best = summary.best_program
    held = summary.held_out.get(best) if best is not None else None
    record = {
        "arm": item.arm,
        "repeat": item.repeat,
        "seed": item.config.seed,
        "stop_reason": summary.stop_reason,
        "best_program": best,
        "held_out": {"successes": held.successes, "n": held.n} if held else None,
        "candidates": summary.candidates,
        "episodes": summary.episodes,
        "finished": time.time(),
    }
    (item.path / analysis.ARM_RUN_DONE).write_text(json.dumps(record, indent=1))
    verb = "resumed" if resume else "ran"
    return f"{verb}: best program {best}, held-out {held.text() if held else 'not scored'}"


def format_table(table: pd.DataFrame, target: float) -> str:
    """The ablation table as text: one line per arm."""
    header = f"{'arm':<8} {'runs':>4}  {'held-out mean':>13}  {'95% interval':>12}  {'pooled':>9}  "
    header += f"{'Wilson':>9}  {f'to {target:.0%} (median)':>16}  reached"
    lines = [header]
    for row in table.itertuples():
        interval = "-" if math.isnan(row.low) else f"{row.low:.2f}-{row.high:.2f}"
        wilson = "-" if math.isnan(row.pooled_low) else f"{row.pooled_low:.2f}-{row.pooled_high:.2f}"
        mean = "-" if math.isnan(row.held_out_mean) else f"{row.held_out_mean:.2f}"
        median = row.median_candidates_to_target
        to_target = "-" if math.isnan(median) else ("not reached" if math.isinf(median) else f"{median:g}")
        lines.append(
            f"{row.arm:<8} {row.runs:>4}  {mean:>13}  {interval:>12}  {row.pooled:>9}  {wilson:>9}  "
            f"{to_target:>16}  {row.reached}"
        )
    lines.append("95% interval: Student t over the repeats' held-out success (needs 2 or more repeats);")
    lines.append("pooled: all their held-out episodes, with the Wilson interval;")
    lines.append("to target: candidates spent when the run's best (confirmed) first reached it.")
    return "\n".join(lines)


def _parse_arms(text: str) -> list[str]:
    arms = [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in arms if a not in ARMS]
    if unknown:
        raise UsageError(f"unknown arm {unknown[0]!r} (known: {', '.join(ARMS)})")
    if not arms or len(set(arms)) != len(arms):
        raise UsageError(f"--arms needs distinct arms from {', '.join(ARMS)}, got {text!r}")
    return arms


def _parser() -> ArgumentParser:
    parser = ArgumentParser(prog="python -m evo_aor.ablate", description=__doc__.splitlines()[0])
    parser.add_argument("task", help=", ".join(TASKS))
    parser.add_argument("--arms", default="single,islands", help="comma-separated: single, islands")
    parser.add_argument("--repeats", type=int, default=3, help="runs per arm (default 3)")
    parser.add_argument("--target", type=float, default=DEFAULT_TARGET, help="success rate to reach (default 0.8)")
    parser.add_argument("--out", help="ablation directory (default results/ablation-<id>); existing: resumed")
    parser.add_argument("--config", help="a TOML file of search settings (keys as in SearchConfig)")
    parser.add_argument("--verbose", action="store_true", help="show each search's live view")
    add_config_flags(parser, skip=("task", "single_lineage"))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    task = get_task(args.task).name
    arms = _parse_arms(args.arms)
    if args.repeats < 1:
        raise UsageError(f"--repeats must be at least 1, got {args.repeats}")
    if not 0.0 < args.target <= 1.0:
        raise UsageError(f"--target must be in (0, 1], got {args.target}")
    args.task = task
    base = config_from_args(args)
    for path in seed_program_files(base.task, base.islands_dir):
        Program.from_file(path)  # a broken seed program is an input error, before anything is written
    out = Path(args.out) if args.out else Path("results") / f"ablation-{new_ablation_id(base)}"
    prepare(out, base, arms, args.repeats, args.target)
    print(f"ablation {out}: arms {', '.join(arms)}, {args.repeats} repeat(s), budget {base.budget}", file=sys.stderr)
    for item in plan(base, arms, args.repeats, out):
        name = f"{item.arm} r{item.repeat} (seed {item.config.seed})"
        if not item.finished:
            print(f"{name}: running, log {item.path / 'search.log'}", file=sys.stderr)
        print(f"{name}: {run_arm(item, quiet=not args.verbose)}", file=sys.stderr)
    ablation = analysis.load_ablation(out)
    print(format_table(analysis.ablation_table(ablation), ablation.target))
    print(f"ablation directory: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
