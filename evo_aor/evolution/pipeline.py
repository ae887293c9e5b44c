"""A candidate's way through its stages, as decisions over plain data; the engine carries them out.

  founders: search -> selection -> scored (admitted to their island)
  children: cascade (the first search seeds) -> search (the rest, only if the child can still
            reach its parent's successes) -> selection (only if it could become the island best or
            take an archive cell) -> decided
  finals:   held_out (scored once at the end; never shown to a mutator)

Nothing here touches islands or the database.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from evo_aor.config import SearchConfig
from evo_aor.evolution.islands import Island
from evo_aor.evolution.population import Population
from evo_aor.evolution.scoring import can_still_reach
from evo_aor.evolution.splits import SeedSplits
from evo_aor.mutators.base import Proposal
from evo_aor.vocab import Role, Split, Stage


@dataclass
class Candidate:
    """A program being evaluated: the stage it is in and the seeds of that stage still to run."""

    program_id: int
    role: str  # Role
    stage: str  # Stage
    queued: list[int] = field(default_factory=list)
    running: set[int] = field(default_factory=set)
    proposal: Proposal | None = None
    rejected: str | None = None  # why it failed to start, once one of its episodes says so

    @property
    def split(self) -> str:
        return Stage(self.stage).split

    @property
    def done(self) -> bool:
        return not self.queued and not self.running

    def to_dict(self) -> dict:
        return {"program_id": self.program_id, "role": self.role, "stage": self.stage}


def stage_seeds(candidate: Candidate, splits: SeedSplits, cascade_seeds: int) -> list[int]:
    """The seeds of the candidate's current stage."""
    search = list(splits.search)
    if candidate.stage == Stage.CASCADE:
        return search[:cascade_seeds]
    if candidate.stage == Stage.SEARCH:
        return search if candidate.role != Role.CHILD else search[cascade_seeds:]
    return list(splits.of(candidate.stage))


def fill_queue(candidate: Candidate, population: Population, cascade_seeds: int) -> None:
    """Queue the stage's seeds that have no result yet (a copy's evidence may be complete)."""
    done = population.results(candidate.program_id, candidate.split)
    seeds = stage_seeds(candidate, population.splits, cascade_seeds)
    candidate.queued = [s for s in seeds if s not in done]
    candidate.running = set()


def priority(candidate: Candidate) -> tuple[int, int]:
    """Founders, then finals, then children, oldest first: finish what was started."""
    order = {Role.FOUNDER: 0, Role.FINAL: 1, Role.CHILD: 2}[candidate.role]
    return (order, candidate.program_id)


@dataclass(frozen=True)
class NextStage:
    stage: str


@dataclass(frozen=True)
class FinalScored:
    pass


@dataclass(frozen=True)
class FounderScored:
    pass


@dataclass(frozen=True)
class CascadeStopped:
    target: int  # the parent's successes on the search seeds, out of reach


@dataclass(frozen=True)
class ChildDecided:
    pass


Decision = NextStage | FinalScored | FounderScored | CascadeStopped | ChildDecided


def after_stage(candidate: Candidate, population: Population, island: Island, config: SearchConfig) -> Decision:
    """What follows a candidate's finished stage."""
    if candidate.role == Role.FINAL:
        return FinalScored()
    if candidate.role == Role.FOUNDER:
        if candidate.stage == Stage.SEARCH and config.selection_seeds:
            return NextStage(Stage.SELECTION)
        return FounderScored()
    parent = population.meta[candidate.program_id].parent_ids[0]
    if candidate.stage == Stage.CASCADE:
        target = population.score(parent, Split.SEARCH).successes
        results = population.results(candidate.program_id, Split.SEARCH)
        if can_still_reach(results, list(population.splits.search), target):
            return NextStage(Stage.SEARCH)
        return CascadeStopped(target)
    if (
        candidate.stage == Stage.SEARCH
        and config.selection_seeds
        and promising(candidate.program_id, population, island, config.arm != "islands")
    ):
        return NextStage(Stage.SELECTION)
    return ChildDecided()


def promising(program_id: int, population: Population, island: Island, single_lineage: bool) -> bool:
    """Worth re-evaluating on the selection seeds: it could be the island's new best or take an
    archive cell."""
    score = population.score(program_id, Split.SEARCH)
    if score.successes == 0:
        return False
    # Equal success on the search seeds is a tie the selection seeds must settle, whatever the
    # tie-breaks say (a faster 16/16 may still fail more often elsewhere).
    best = population.score(island.best, Split.SEARCH) if island.best is not None else None
    if best is None or score.rate >= best.rate:
        return True
    if single_lineage:
        return False
    holder = island.archive.get(population.descriptor(program_id))
    return holder is None or score.rate > population.score(holder, Split.SEARCH).rate
