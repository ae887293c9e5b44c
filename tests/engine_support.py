"""A scripted mutator and a small config for engine tests.

The scripted mutator is a real implementation of the Mutator interface (like any plugin would be):
it returns sources chosen by the test, so each test controls exactly what the engine sees.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from support import TESTS

from evo_aor.config import SearchConfig
from evo_aor.evolution.scoring import Score
from evo_aor.mutators.base import MutationContext, Proposal
from evo_aor.vocab import Kind

ISLANDS_DIR = TESTS / "islands"
GRASP = (ISLANDS_DIR / "lift" / "grasp.py").read_text()
BLIND = (ISLANDS_DIR / "lift" / "blind.py").read_text()

# Seeds, horizon and budgets sized so a search takes seconds: Lift succeeds in about 70 steps.
SMALL = SearchConfig(
    task="lift",
    islands=2,
    mutator="tune",
    budget=4,
    workers=2,
    search_seeds=3,
    cascade_seeds=1,
    selection_seeds=1,
    held_out_seeds=2,
    horizon=90,
    islands_dir=str(ISLANDS_DIR),
)


def blind_variant(down_steps: int) -> str:
    """A blind program that is not a duplicate of the founder (different PARAMS)."""
    return BLIND.replace('"down_steps": (8, 1, 50)', f'"down_steps": ({down_steps}, 1, 50)')


def grasp_variant(grasp_steps: int) -> str:
    """A grasp program that is not a duplicate of the founder (different PARAMS)."""
    return GRASP.replace('"grasp_steps": (15, 5, 40)', f'"grasp_steps": ({grasp_steps}, 5, 40)')


def small(**changes) -> SearchConfig:
    return replace(SMALL, **changes)


class ScriptedMutator:
    """Proposes `script(context)`; records what it was asked and told."""

    name = "scripted"
    concurrent = False
    overlap = True
    kinds = (Kind.REFLECT, Kind.CROSSOVER, Kind.EXPLORE)  # the engine asks; the script decides
    calls_per_proposal = 0

    def __init__(self, script: Callable[[MutationContext], str | None]):
        self.script = script
        self.contexts: list[MutationContext] = []
        self.feedbacks: list[tuple[Score | None, Score]] = []

    def evidence_seeds(self, context: MutationContext) -> list[int]:
        return []

    def propose(self, context: MutationContext) -> Proposal:
        self.contexts.append(context)
        source = self.script(context)
        return Proposal(source, "reflect", self.name, reason=None if source else "script gave nothing")

    def feedback(self, proposal: Proposal, child: Score | None, parent: Score) -> None:
        self.feedbacks.append((child, parent))


def run_engine(config: SearchConfig, mutator, out, status_every_s: float = 10.0, backend=None):
    """Run the real engine with `mutator` on real workers (loky unless `backend` says otherwise);
    returns (summary, Run tables)."""
    from evo_aor.analysis.live import LiveView
    from evo_aor.evolution.engine import Engine
    from evo_aor.paths import seed_program_files
    from evo_aor.runs.results import load
    from evo_aor.runs.rundir import create_run
    from evo_aor.workers.pool import Backend, EpisodePool

    run_dir = create_run(config, out)
    try:
        founders = seed_program_files(config.task, config.islands_dir)
        view = LiveView(run_dir.log_path, interval_s=status_every_s, quiet=True)
        pool = EpisodePool(backend or Backend(workers=config.workers, memory_mb=config.worker_memory_mb))
        try:
            summary = Engine(run_dir, mutator, pool, founders, view).run()
        finally:
            pool.close()
    finally:
        run_dir.close()
    return summary, load(out)


def blind_islands(tmp_path):
    folder = tmp_path / "islands" / "lift"
    folder.mkdir(parents=True)
    (folder / "blind.py").write_text(BLIND)
    return str(tmp_path / "islands")


def llm_config(tmp_path, **changes):
    settings = {
        "islands": 1,
        "single_lineage": True,
        "mutator": "llm",
        "budget": 2,
        "workers": 1,
        "held_out_seeds": 0,
        "failure_episodes": 2,
        "islands_dir": blind_islands(tmp_path),
    }
    return small(**(settings | changes))
