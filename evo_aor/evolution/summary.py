"""What a run reports: `Progress` while it runs (for the live view, each tick) and `Summary` at the
end. Both are plain data built by the engine; nothing reads back into it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from evo_aor.evolution.islands import Island
from evo_aor.evolution.population import Population
from evo_aor.evolution.scoring import Score


def island_row(island: Island, population: Population) -> dict:
    """One island as the live view and the summary show it."""
    best = population.confirmed(island.best) if island.best is not None else None
    return {
        "island": island.index,
        "best": island.best,
        "score": best.text() if best else "-",
        "rate": best.rate if best else None,
        "generation": island.generation,
        "stagnation": island.stagnation,
        "members": len(island.members),
        "families": sorted({population.meta[p].family for p in island.members}),
        "archive": len(island.archive),
        "restarts": island.restarts,
        "last_mutation": island.last_mutation,
    }


@dataclass(frozen=True)
class Progress:
    """A running search at one moment."""

    candidates: int
    budget: int
    episodes: int  # search, selection and evidence episodes, running ones included
    elapsed_s: float  # this session
    utilisation: float | None  # share of worker time spent in episodes this session; None if none ran
    saved_by_cascade: int
    islands: list[dict]
    children: int
    llm: dict | None = None  # RunDatabase.call_totals, for mutators that call an LLM
    held_out: tuple[int, int] | None = None  # held-out episodes done and in all, once the finals started


@dataclass
class Summary:
    """What a finished (or stopped) run reports."""

    run_dir: Path
    stop_reason: str
    best_program: int | None
    best_path: Path | None
    held_out: dict[int, Score]
    islands: list[dict]
    candidates: int
    episodes: int
    saved_by_cascade: int
    utilisation: float | None  # share of worker time spent in episodes this session; None if none ran
    founder_best: int | None
    children: int = 0  # candidates that were programs (evaluated, stopped, duplicate or rejected)
    failed: str | None = None  # why the run could not go on (then it exits with code 1)
    llm: dict = field(default_factory=dict)  # calls, tokens, cost and prompt sizes of the whole run
    weaker_sandbox: dict = field(default_factory=dict)  # layers this session's episodes went without, by choice
