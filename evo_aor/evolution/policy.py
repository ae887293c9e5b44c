"""Island policy: which island proposes next, from which parent, what kind of child, and what a
decided program does to its island (best, archive, migration, restart, periodic reset).

Pure functions over islands and the population; random choices draw from generators keyed by what
they decide (`rng_for`), so a resumed run repeats them. What happened comes back as `Note`s, which
the engine writes as events.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from evo_aor.evolution.islands import (
    Island,
    SamplingConfig,
    archive_improves,
    choose_reseed,
    is_new_best,
    sample_parent,
)
from evo_aor.evolution.population import Population
from evo_aor.vocab import Event, Kind, Split

CROSSOVER_PROBABILITY = 0.15


@dataclass(frozen=True)
class Note:
    """Something a decision did, for the run's events."""

    event: str  # Event
    message: str
    island: int | None = None
    program_id: int | None = None
    detail: dict = field(default_factory=dict)


def rng_for(run_seed: int, purpose: str, island: int, generation: int) -> np.random.Generator:
    """The generator of one decision: the same run seed, purpose, island and generation give the
    same draws, whatever happened before (a resume repeats them)."""
    return np.random.default_rng([run_seed, island, generation, sum(map(ord, purpose))])


def next_island(islands: Sequence[Island], busy: Sequence[int]) -> Island:
    """Round-robin: the island with the fewest children decided or in flight goes next (`busy`:
    the island of each proposal and child in flight)."""
    busy = list(busy)
    return min(islands, key=lambda island: (island.generation + busy.count(island.index), island.index))


def choose_parent(
    island: Island, population: Population, sampling: SamplingConfig, rng: np.random.Generator, arm: str
) -> int:
    """Best of N: always the island's founder. The AOR loop: the island's best (or before it has one,
    its best member on the search seeds). Islands: a FunSearch-style draw (islands.sample_parent)."""
    if arm == "independent":
        return min(m for m in island.members if population.meta[m].kind in (Kind.FOUNDER, Kind.RESEED))
    search = {m: population.score(m, Split.SEARCH) for m in island.members}
    if arm == "single" or island.best is None:
        return island.best if island.best is not None else max(search, key=lambda m: search[m].key)
    lengths = {m: population.meta[m].length for m in island.members}
    return sample_parent(island, search, lengths, rng, sampling)


def choose_kind(
    island: Island,
    islands: Sequence[Island],
    kinds: Sequence[str],
    explore_now: bool,
    stagnation_generations: int,
    single_lineage: bool,
    rng: np.random.Generator,
) -> str:
    """Explore when asked to or when the island stagnates for half the restart limit; crossover now
    and then when another island has a best; reflect otherwise. `kinds`: what the mutator makes;
    `single_lineage`: any one-island arm (the AOR loop, best of N), which only reflects."""
    if len(kinds) == 1:
        return kinds[0]
    if Kind.EXPLORE in kinds and (
        explore_now or (not single_lineage and island.stagnation >= max(2, stagnation_generations // 2))
    ):
        return Kind.EXPLORE
    others = [other.best for other in islands if other.index != island.index and other.best is not None]
    if Kind.CROSSOVER in kinds and others and not single_lineage and rng.random() < CROSSOVER_PROBABILITY:
        return Kind.CROSSOVER
    return Kind.REFLECT


def choose_partner(island: Island, islands: Sequence[Island], parent_id: int, rng: np.random.Generator) -> int | None:
    """A crossover partner: another island's best or an elite of this island's archive."""
    pool = [other.best for other in islands if other.index != island.index and other.best is not None]
    pool += [p for p in island.archive.values() if p != parent_id]
    return int(pool[rng.integers(len(pool))]) if pool else None


def admit(
    island: Island, program_id: int, population: Population, single_lineage: bool, confirmed: bool = True
) -> list[Note]:
    """Make the program a member; on confirmed evidence, let it take the island best and its archive
    cell where it beats their holders (Wilson lower bound, then tie-breaks)."""
    if program_id not in island.members:
        island.members.append(program_id)
    if not confirmed:
        return []
    notes = []
    holders = {program_id, island.best, *island.archive.values()} - {None}
    scores = {p: population.confirmed(p) for p in holders}
    if is_new_best(island, scores[program_id], scores):
        previous, island.best = island.best, program_id
        island.last_improvement = island.generation
        notes.append(
            Note(
                Event.NEW_BEST,
                f"island {island.index}: program {program_id} {scores[program_id].text()}"
                + (f" replaces {previous}" if previous is not None else ""),
                island.index,
                program_id,
            )
        )
    cell = population.descriptor(program_id)
    if not single_lineage and archive_improves(island, cell, scores[program_id], scores):
        island.archive[cell] = program_id
        message = f"island {island.index}: program {program_id} holds cell {cell}"
        notes.append(Note(Event.ARCHIVE, message, island.index, program_id))
    return notes


def mean_generation(islands: Sequence[Island]) -> int:
    return sum(i.generation for i in islands) // len(islands)


def due(generation: int, every: int | None, last: int) -> bool:
    """Is a periodic action (migration, reset) due at this generation, not yet done there?"""
    return bool(every) and bool(generation) and generation % every == 0 and generation > last


def reseed_founder(island: Island, islands: Sequence[Island], population: Population, rng) -> int | None:
    """A founder of another strategy family for a restarted island (see islands.choose_reseed)."""
    families = [{population.meta[p].family for p in other.members} for other in islands]
    return choose_reseed(island, population.founders(), families, rng)
