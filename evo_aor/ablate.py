"""Single lineage, islands and best of N, at equal budgets: `python -m evo_aor.ablate TASK`.

    python -m evo_aor.ablate stack --arms single,islands,independent --repeats 3 --budget 40
        [--target 0.8] [--mutator tune] [--out results/ablation-<id>] [--answered-by TEXT]
        [--one-at-a-time] [any search flag: --islands 4, --max-llm-calls 15, --evidence paper...]
    python -m evo_aor.ablate --export ABLATION_DIR OUT_DIR

Each arm runs every repeat as a normal search (its own run directory `<arm>-r<k>` inside the
ablation directory) with the same settings and budget; repeat k of every arm uses the run seed
`--seed + k`, so the arms share seed splits repeat by repeat and the repeats differ. Arms: `single`
is the paper's AOR loop (`--single-lineage`), `islands` the island model, `independent` best of N
(`--independent`: every child from the founder, asked alike). The arm-repeats run at the same time,
sharing one pool of `--workers` workers, so an inbox ablation has a request of every run open at
once (`--one-at-a-time` runs them in turn). Running the same command again with `--out` on an
existing ablation resumes it: finished arm-repeats are skipped, an interrupted one is resumed. At the
end it prints per arm the mean final held-out success of the best program with a 95% interval, and
the median number of candidates the runs needed to reach `--target` (confirmed success of the run's
best). `--export` writes the small summaries a results folder keeps (see `export`).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import pandas as pd
import tomli_w

from evo_aor import analysis
from evo_aor.cli import ArgumentParser, UsageError, run_cli
from evo_aor.config import SearchConfig, make_config
from evo_aor.paths import seed_program_files
from evo_aor.program import Program
from evo_aor.runs.rundir import DATABASE_FILE
from evo_aor.search import add_config_flags, config_from_args
from evo_aor.search import run as run_search

ARMS = {"single": {"single_lineage": True}, "islands": {}, "independent": {"independent": True}}  # arm -> settings
ARM_SETTINGS = ("single_lineage", "independent")
RUN_MANIFEST = "manifest.toml"  # in each arm-repeat's run directory: its arm and who answered it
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
        ArmRepeat(arm, k, replace(base, seed=base.seed + k, **ARMS[arm]), out / f"{arm}-r{k}")
        for k in range(repeats)
        for arm in arms
    ]


def prepare(out: Path, base: SearchConfig, arms: list[str], repeats: int, target: float, answered_by: str) -> None:
    """Create the ablation directory, or check that an existing one was made with the same settings."""
    manifest = out / analysis.ABLATION_MANIFEST
    if manifest.is_file():
        recorded = tomllib.loads(manifest.read_text()).get("search", {})
        differing = base.differences(make_config(**recorded), ignore=ARM_SETTINGS)
        if differing:
            raise UsageError(f"{out} was made with other settings ({', '.join(differing)} differ)")
    elif out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} exists and is not an ablation directory")
    out.mkdir(parents=True, exist_ok=True)
    search = {k: v for k, v in asdict(replace(base, single_lineage=False, independent=False)).items() if v is not None}
    data = {"task": base.task, "arms": arms, "repeats": repeats, "target": target, "answered_by": answered_by}
    manifest.write_text(tomli_w.dumps(data | {"search": search}))


def run_arm(item: ArmRepeat, answered_by: str, quiet: bool = True, pool=None) -> str:
    """Run (or resume, or skip) one arm-repeat; returns what happened, in a few words."""
    if item.finished:
        return "finished earlier, skipped"
    resume = item.path if (item.path / DATABASE_FILE).is_file() else None
    item.path.mkdir(parents=True, exist_ok=True)
    (item.path / RUN_MANIFEST).write_text(tomli_w.dumps({"arm": item.arm, "answered_by": answered_by}))
    summary = run_search(item.config, out=None if resume else item.path, resume=resume, quiet=quiet, pool=pool)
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


def _run_and_say(item: ArmRepeat, answered_by: str, quiet: bool, pool=None) -> None:
    name = f"{item.arm} r{item.repeat} (seed {item.config.seed})"
    if not item.finished:
        print(f"{name}: running, log {item.path / 'search.log'}", file=sys.stderr)
    print(f"{name}: {run_arm(item, answered_by, quiet=quiet, pool=pool)}", file=sys.stderr)


def run_together(items: list[ArmRepeat], base: SearchConfig, answered_by: str, quiet: bool) -> None:
    """Every arm-repeat at once, each in a thread with its own run directory and database, all on one
    pool of `base.workers` workers (the episodes queue there)."""
    from evo_aor.workers.pool import Backend, EpisodePool

    pool = EpisodePool(Backend(base.backend, base.workers, base.scheduler, memory_mb=base.worker_memory_mb))
    try:
        with ThreadPoolExecutor(max_workers=len(items), thread_name_prefix="arm") as threads:
            futures = [threads.submit(_run_and_say, item, answered_by, quiet, pool) for item in items]
            for future in futures:
                future.result()  # an error in one arm-repeat ends the ablation with its message
    finally:
        pool.close()


def export(ablation_dir: Path, out: Path) -> list[Path]:
    """The small summaries a results folder keeps of an ablation: the table, the manifest, the
    curves, and per arm-repeat `<arm>-r<k>.json` (task, held-out success, LLM calls, ...) beside its
    best program `<arm>-r<k>.py`."""
    from evo_aor.analysis import ablation_plots

    ablation = analysis.load_ablation(ablation_dir)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ablation.path / analysis.ABLATION_MANIFEST, out / analysis.ABLATION_MANIFEST)
    (out / "table.txt").write_text(format_table(analysis.ablation_table(ablation), ablation.target) + "\n")
    ablation_plots.ablation_curves(ablation).savefig(out / "curves.png", dpi=110, bbox_inches="tight")
    written = [out / analysis.ABLATION_MANIFEST, out / "table.txt", out / "curves.png"]
    for row in analysis.ablation_runs(ablation).itertuples():
        arm_run = next(r for r in ablation.arms[row.arm] if r.repeat == row.repeat)
        name = arm_run.path.name
        (out / f"{name}.json").write_text(json.dumps(_run_summary(ablation, arm_run, row), indent=1) + "\n")
        written.append(out / f"{name}.json")
        if not pd.isna(row.best):
            shutil.copyfile(arm_run.path / "programs" / f"{int(row.best):05d}.py", out / f"{name}.py")
            written.append(out / f"{name}.py")
    return written


def _run_summary(ablation, arm_run, row) -> dict:
    manifest_file = arm_run.path / RUN_MANIFEST
    manifest = tomllib.loads(manifest_file.read_text()) if manifest_file.is_file() else {}

    def number(value):
        return None if value is None or pd.isna(value) or math.isinf(value) else float(value)

    return {
        "task": ablation.manifest["task"],
        "arm": row.arm,
        "repeat": int(row.repeat),
        "seed": int(row.seed),
        "held_out_success": number(row.held_out),
        "held_out": {"successes": int(row.held_out_successes), "n": int(row.held_out_n)},
        "llm_calls": int(row.llm_calls),
        "calls_to_selection_95": number(row.calls_to_selection_95),
        "founder_failure_gone": None if row.founder_failure_gone is None else bool(row.founder_failure_gone),
        "tokens_per_call": number(row.tokens_per_call),
        "answered_by": manifest.get("answered_by", ""),
        "run": json.loads((arm_run.path / analysis.ARM_RUN_DONE).read_text()),
    }


def _export_cli(args) -> int:
    source, out = (Path(p) for p in args.export)
    for path in export(source, out):
        print(path)
    return 0


def format_table(table: pd.DataFrame, target: float) -> str:
    """The ablation table as text: one line per arm (with the LLM columns when calls were made)."""
    llm = bool(table["llm_calls"].sum()) if len(table) else False
    header = f"{'arm':<11} {'runs':>4}  {'held-out mean':>13}  {'95% interval':>12}  {'pooled':>9}  "
    header += f"{'Wilson':>9}  {f'to {target:.0%} (median)':>16}  reached"
    if llm:
        header += f"  {'calls':>5}  {'calls to 95% sel.':>17}  {'founder failure gone':>20}  {'tokens/call':>11}"
    lines = [header]
    for row in table.itertuples():
        interval = "-" if math.isnan(row.low) else f"{row.low:.2f}-{row.high:.2f}"
        wilson = "-" if math.isnan(row.pooled_low) else f"{row.pooled_low:.2f}-{row.pooled_high:.2f}"
        mean = "-" if math.isnan(row.held_out_mean) else f"{row.held_out_mean:.2f}"
        line = (
            f"{row.arm:<11} {row.runs:>4}  {mean:>13}  {interval:>12}  {row.pooled:>9}  {wilson:>9}  "
            f"{_median_text(row.median_candidates_to_target):>16}  {row.reached}"
        )
        if llm:
            to_95 = f"{_median_text(row.median_calls_to_selection_95)} ({row.reached_selection_95})"
            tokens = "-" if math.isnan(row.tokens_per_call) else f"{row.tokens_per_call:,.0f}"
            line += f"  {row.llm_calls:>5}  {to_95:>17}  {row.founder_failure_gone:>20}  {tokens:>11}"
        lines.append(line)
    lines.append("95% interval: Student t over the repeats' held-out success (needs 2 or more repeats);")
    lines.append("pooled: all their held-out episodes, with the Wilson interval;")
    lines.append("to target: candidates spent when the run's best (confirmed) first reached it.")
    if llm:
        lines.append("calls to 95% sel.: LLM calls (repairs included) when the best first reached 95% on its selection")
        lines.append("seeds (median, runs that did); founder failure gone: runs whose best shows none of its founder's")
        lines.append("dominant held-out failure; tokens/call: input tokens as reported, or estimated from the prompt.")
    return "\n".join(lines)


def _median_text(median: float) -> str:
    return "-" if math.isnan(median) else ("not reached" if math.isinf(median) else f"{median:g}")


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
    parser.add_argument("task", nargs="?", help="any task of the suite")
    parser.add_argument("--answered-by", default="", help="who answers the LLM requests (recorded in the manifests)")
    parser.add_argument("--one-at-a-time", action="store_true", help="run the arm-repeats in turn, not together")
    parser.add_argument("--export", nargs=2, metavar=("ABLATION_DIR", "OUT_DIR"), help="write its summaries, then stop")
    parser.add_argument("--arms", default="single,islands", help="comma-separated: single, islands, independent")
    parser.add_argument("--repeats", type=int, default=3, help="runs per arm (default 3)")
    parser.add_argument("--target", type=float, default=DEFAULT_TARGET, help="success rate to reach (default 0.8)")
    parser.add_argument("--out", help="ablation directory (default results/ablation-<id>); existing: resumed")
    parser.add_argument("--config", help="a TOML file of search settings (keys as in SearchConfig)")
    parser.add_argument("--verbose", action="store_true", help="show each search's live view")
    add_config_flags(parser, skip=("task", *ARM_SETTINGS))
    return parser


def main(argv: list[str] | None = None) -> int:
    from evo_aor.sim.tasks import get_task  # the simulator, once run_cli holds the secrets

    args = _parser().parse_args(argv)
    if args.export:
        return _export_cli(args)
    if not args.task:
        raise UsageError("give a task, or --export ABLATION_DIR OUT_DIR")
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
    prepare(out, base, arms, args.repeats, args.target, args.answered_by)
    print(f"ablation {out}: arms {', '.join(arms)}, {args.repeats} repeat(s), budget {base.budget}", file=sys.stderr)
    items = plan(base, arms, args.repeats, out)
    if args.one_at_a_time or len(items) == 1:
        for item in items:
            _run_and_say(item, args.answered_by, not args.verbose)
    else:
        run_together(items, base, args.answered_by, not args.verbose)
    ablation = analysis.load_ablation(out)
    print(format_table(analysis.ablation_table(ablation), ablation.target))
    print(f"ablation directory: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
