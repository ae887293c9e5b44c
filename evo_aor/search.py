"""Island search over policy programs: `python -m evo_aor.search TASK` and `evo_aor.search.run(config)`.

    python -m evo_aor.search stack [--islands 4] [--mutator tune|llm] [--llm anthropic|inbox|replay:DIR]
        [--budget N] [--workers 2] [--out DIR] [--resume DIR] [--config FILE.toml] [--single-lineage]
        [--backend dask --scheduler ADDRESS|local] [--allow-weaker-sandbox LAYER[,LAYER]]

With no API key and no explicit mutator it runs the offline `tune` mutator and says so. Before the
first episode a real policy process is started where episodes run, and every sandbox layer its jail
lacks is one line on stderr; a missing layer refuses the run (exit code 2, nothing written) unless
`--allow-weaker-sandbox` names it, and then the run's config, events, summary and every outcome say
so. A run that cannot go on (its proposals keep failing for one reason, a replay that no longer
fits) stops with that reason on one line and exit code 1; bad input is one line and exit code 2,
before anything is written.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, get_args, get_type_hints

from evo_aor.analysis.live import LiveView
from evo_aor.cli import UsageError, run_cli
from evo_aor.config import (
    LEGACY_KEYS,
    MACHINE_SETTINGS,
    SECTION_OF,
    SECTIONS,
    ConfigError,
    SearchConfig,
    load_config_file,
    make_config,
)
from evo_aor.paths import seed_program_files
from evo_aor.program import Program
from evo_aor.runs.rundir import RunDirectory, create_run, discard_run, open_run
from evo_aor.sandbox.layers import check_reports, weaker_text
from evo_aor.secrets import has_secret

if TYPE_CHECKING:  # the engine, tasks and workers import the simulator: only once a run starts
    from evo_aor.evolution.summary import Summary
    from evo_aor.mutators.base import Mutator
    from evo_aor.workers.pool import EpisodePool


def run(
    config: SearchConfig,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    quiet: bool = False,
    results_root: str | Path = "results",
    pool: EpisodePool | None = None,
) -> Summary:
    """Run (or resume) a search; the Python API behind the CLI. Raises SandboxRefused when a sandbox
    layer is missing where episodes run and `config.allow_weaker_sandbox` does not name it. `pool`:
    workers shared with other searches (an ablation's), used and left open; else the config's own."""
    from evo_aor.sim.episode_config import episode_config_for
    from evo_aor.sim.tasks import get_task
    from evo_aor.workers.pool import Backend, EpisodePool

    config = make_config(**{f.name: getattr(config, f.name) for f in fields(config)})
    get_task(config.task)
    founders = seed_program_files(config.task, config.islands_dir)
    for path in founders:
        Program.from_file(path)  # a broken seed program is an input error, before anything is written
    check_mutator_ready(config)
    own = pool is None
    if own:
        pool = EpisodePool(Backend(config.backend, config.workers, config.scheduler, memory_mb=config.worker_memory_mb))
    try:
        weaker = check_reports(pool.sandbox_reports(episode_config_for(config).limits), config.weaker_sandbox)
        return _run_in(pool, config, founders, weaker, out, resume, quiet, results_root)
    finally:
        if own:
            pool.close()


def _run_in(
    pool: EpisodePool,
    config: SearchConfig,
    founders: list[Path],
    weaker: dict[str, str],
    out: str | Path | None,
    resume: str | Path | None,
    quiet: bool,
    results_root: str | Path,
) -> Summary:
    """The run itself, once its pool's sandbox is known: a new or resumed run directory, the engine."""
    from evo_aor.evolution.engine import Engine

    target = Path(out) if out else None
    existed = target is not None and target.exists()
    run_dir = open_run(resume, expected=config) if resume else create_run(config, out, results_root)
    try:
        if resume and run_dir.config.allow_weaker_sandbox != config.allow_weaker_sandbox:
            run_dir.update_config(allow_weaker_sandbox=config.allow_weaker_sandbox)  # this machine's choice
        if weaker:
            run_dir.db.add_event("sandbox", weaker_text(weaker), **weaker)
        mutator = make_mutator(run_dir)
        view = LiveView(run_dir.log_path, quiet=quiet)
        return Engine(run_dir, mutator, pool, founders, view).run()
    except BaseException:
        if not resume and not run_dir.db.count("evaluations"):
            run_dir.close()
            discard_run(run_dir.path, keep_folder=existed)  # nothing was done: leave nothing half-made
        raise
    finally:
        run_dir.close()


def check_mutator_ready(config: SearchConfig) -> None:
    """Input errors of the mutator's setup, found before a run directory is made."""
    if config.mutator != "llm":
        return
    if config.llm == "anthropic" and not has_secret("ANTHROPIC_API_KEY"):
        raise ConfigError(
            "the anthropic backend needs an API key: set ANTHROPIC_API_KEY (or use --llm inbox, or --mutator tune)"
        )
    if config.llm.startswith("replay:"):
        from evo_aor.mutators.llm.mutator import recorded_replies

        recorded_replies(Path(config.llm.split(":", 1)[1]))


def make_mutator(run_dir: RunDirectory) -> Mutator:
    config = run_dir.config
    if config.mutator == "tune":
        from evo_aor.mutators.tune import TuneMutator

        return TuneMutator(run_dir.path, run_seed=config.seed)
    from evo_aor.mutators.llm.mutator import make_llm_mutator

    return make_llm_mutator(run_dir)


def _parser() -> argparse.ArgumentParser:
    """Every SearchConfig field is a flag (--budget, --cascade-seeds, --single-lineage, ...)."""
    from evo_aor.sim.tasks import TASKS

    parser = argparse.ArgumentParser(prog="python -m evo_aor.search", description=__doc__.splitlines()[0])
    parser.add_argument("task", nargs="?", help=f"{', '.join(TASKS)} (taken from the run on --resume)")
    add_config_flags(parser)
    parser.add_argument("--config", help="a TOML file of settings (keys as in SearchConfig)")
    parser.add_argument("--out", help="run directory (default results/<run-id>)")
    parser.add_argument("--resume", help="continue the run in this directory to the same budget")
    parser.add_argument("--quiet", action="store_true")
    return parser


METAVARS = {"allow_weaker_sandbox": "LAYER[,LAYER]"}


def add_config_flags(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ("task",)) -> None:
    """A flag per SearchConfig field but those in `skip`, defaulting to None (unset); other commands
    that start searches (the ablation) share them."""
    hints = get_type_hints(SearchConfig)
    groups = {section: parser.add_argument_group(f"{section} settings") for section in SECTIONS}
    for field in fields(SearchConfig):
        if field.name in skip:
            continue
        group = groups[SECTION_OF[field.name]]
        flag = "--" + field.name.replace("_", "-")
        kind = hints[field.name]
        if kind is bool:
            group.add_argument(flag, action=argparse.BooleanOptionalAction, default=None)
        else:
            base = next((t for t in get_args(kind) if t is not type(None)), kind)
            metavar = METAVARS.get(field.name, field.name.upper())
            group.add_argument(flag, type=base, default=None, metavar=metavar)
    for old, (new, _) in LEGACY_KEYS.items():  # flags of earlier releases
        flag = "--" + old.replace("_", "-")
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=f"old form of --{new}")


def config_from_args(args: argparse.Namespace) -> SearchConfig:
    settings = load_config_file(args.config) if args.config else {}
    known = {f.name for f in fields(SearchConfig)}
    for name, value in vars(args).items():
        if name in known and value is not None:
            settings[name] = value
    for old, (new, values) in LEGACY_KEYS.items():
        if getattr(args, old, None) is not None and new not in settings:
            settings[new] = values[getattr(args, old)]
    if "mutator" not in settings:
        if has_secret("ANTHROPIC_API_KEY"):
            settings["mutator"] = "llm"
        else:
            print(
                "no ANTHROPIC_API_KEY and no --mutator: using the offline tune mutator (Optuna over PARAMS)",
                file=sys.stderr,
            )
            settings["mutator"] = "tune"
    return make_config(**settings)


def main(argv: list[str] | None = None) -> int:
    from evo_aor.sim.tasks import TASKS, get_task  # the simulator, once run_cli holds the secrets
    from evo_aor.sim.tasks.base import physics_note

    args = _parser().parse_args(argv)
    if args.resume:
        if not Path(args.resume).is_dir():
            raise UsageError(f"no such run directory: {args.resume}")
        resumed = open_run(args.resume)
        resumed.close()
        if args.task and get_task(args.task).name != resumed.config.task:
            raise UsageError(f"{args.resume} is a {resumed.config.task} run, not {args.task}")
        overrides = {
            k: v
            for k, v in vars(args).items()
            if k in {f.name for f in fields(SearchConfig)} and v is not None and k not in ("task", *MACHINE_SETTINGS)
        }
        changed = sorted(k for k, v in overrides.items() if getattr(resumed.config, k) != v)
        if changed or args.config:
            dropped = ", ".join(changed) or "--config"
            raise UsageError(f"--resume continues {args.resume} with its own config; drop {dropped}")
        machine = ("workers", "backend", "scheduler", "allow_weaker_sandbox")
        where = {k: getattr(args, k) for k in machine if getattr(args, k) is not None}
        config = replace(resumed.config, **where)
    else:
        if not args.task:
            raise UsageError(f"give a task ({', '.join(TASKS)}) or --resume RUN_DIR")
        config = config_from_args(args)
    if note := physics_note(get_task(config.task), config.physics):
        print(note, file=sys.stderr)
    summary = run(config, out=args.out, resume=args.resume, quiet=args.quiet)
    if summary.failed:
        print(f"error: {summary.failed}", file=sys.stderr)
        return 1
    print(f"best program: {summary.best_path}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
