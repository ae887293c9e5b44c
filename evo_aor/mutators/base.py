"""The one interface every mutator implements, and what it is given and gives back.

`Mutator.propose(context) -> Proposal`: the context is plain data, built on the engine thread: the
parent (source, score, per-seed outcomes), a crossover partner when asked for one, lineage memory,
the tabu list of strategies tried on this and other islands, the island's state, what the proposal
may spend, and the evidence episodes the mutator asked for (`evidence_seeds`), which the engine ran
on its workers with key frames before the proposal started. A proposal never calls back into the
engine, so it may run in a thread. The engine does not care which mutator runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from evo_aor.evolution.scoring import Score
from evo_aor.sim.outcome import EpisodeOutcome


@dataclass(frozen=True)
class ProgramView:
    """A program as a mutator sees it."""

    id: int
    source: str
    strategy: str
    family: str
    island: int
    score: Score  # on the search seeds
    outcomes: tuple[EpisodeOutcome, ...] = ()  # search-seed outcomes (no per-step trace)


@dataclass(frozen=True)
class LineageEntry:
    """One earlier attempt on this lineage (Reflexion-style memory): a child of the parent or of
    one of its ancestors, whether or not it was kept."""

    program_id: int
    parent_id: int
    kind: str
    strategy: str
    diagnosis: tuple[str, ...]
    confidence: float | None
    score_change: float | None  # child rate minus parent rate on the seeds the child ran (None: none)
    status: str  # evaluated, stopped (by the cascade), duplicate, rejected
    kept: bool  # an ancestor of the program being mutated now
    seeds_compared: int = 0  # search seeds the child ran (fewer than all when the cascade stopped it)
    search_seeds: int = 0  # search seeds of the run


@dataclass(frozen=True)
class TabuEntry:
    """A strategy tried on the run: where, its best confirmed score (search plus selection seeds),
    and whether a program with it still lives on an island."""

    island: int
    family: str
    strategy: str
    score: Score
    alive: bool = True


@dataclass(frozen=True)
class ProposalBudget:
    """What one proposal may spend, fixed when it starts: its share of what the run has left once the
    proposals already in flight have taken theirs, so proposals in flight together never overshoot a
    run's limits. None means no limit."""

    llm_calls: int | None = None
    cost_usd: float | None = None


class MutatorFatal(RuntimeError):
    """Raised by a mutator that cannot go on at all (a replay that no longer fits the run): the run
    stops with this one-line message instead of dropping proposal after proposal."""


@dataclass(frozen=True)
class MutationContext:
    task: str
    kind: str  # reflect | crossover | explore | tune
    island: int
    generation: int
    parent: ProgramView
    partner: ProgramView | None = None
    previous: ProgramView | None = None  # the parent's own parent, for regression notes
    lineage: tuple[LineageEntry, ...] = ()
    tabu: tuple[TabuEntry, ...] = ()
    stagnation: int = 0
    island_best: Score | None = None
    run_dir: Path | None = None
    budget: ProposalBudget = ProposalBudget()
    # The parent re-run by the engine on the seeds `evidence_seeds` asked for, with key frames saved
    # (outcomes carry the frame paths); empty when none were asked for.
    evidence: tuple[EpisodeOutcome, ...] = ()


@dataclass(frozen=True)
class Proposal:
    """A mutator's answer: a child's source, or None with the reason it gave up."""

    source: str | None
    kind: str
    mutator: str
    strategy: str | None = None
    family: str | None = None  # a new strategy family (explore); None keeps the parent's
    diagnosis: tuple[str, ...] = ()
    confidence: float | None = None
    reason: str | None = None
    # Why there is no child, as a short category ("LLM call failed: RateLimitError"); runs stop when
    # the latest proposals all failed for the same one. None: a child, or a stop on the budget.
    failure: str | None = None
    over_budget: str | None = None  # "llm_calls" or "cost_usd": the share that could not cover another call
    calls: tuple[dict, ...] = ()  # LLM call records, one per round
    token: object = field(default=None, compare=False)  # mutator-private handle for feedback


class Mutator(Protocol):
    name: str
    concurrent: bool  # True if propose is slow and may run in a thread beside evaluation
    overlap: bool  # True if a proposal may be made while other children are still being evaluated
    kinds: tuple[str, ...]  # the kinds of child it makes (Kind: reflect, crossover, explore; tune)
    calls_per_proposal: int  # the most LLM calls one proposal makes (0: it makes none)

    def evidence_seeds(self, context: MutationContext) -> list[int]:
        """Search seeds of the parent to re-run with key frames before `propose` (none: [])."""

    def propose(self, context: MutationContext) -> Proposal: ...

    def feedback(self, proposal: Proposal, child: Score | None, parent: Score) -> None:
        """The child's score on the parent's seeds (None if it was not evaluated)."""
