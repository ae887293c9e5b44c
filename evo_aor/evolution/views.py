"""What a mutator is shown of the run: programs with their outcomes, lineage memory and the tabu
list, built on the engine thread from the population and the run's store (plain data out)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from evo_aor.evolution.islands import Island
from evo_aor.evolution.population import Population
from evo_aor.evolution.scoring import score_on
from evo_aor.mutators.base import LineageEntry, ProgramView, TabuEntry
from evo_aor.runs.rundir import program_file
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.vocab import Kind, Split

LINEAGE_LIMIT = 12


class Views:
    """Builds the views of a run's programs for mutation contexts."""

    def __init__(self, population: Population, store, run_path: Path):
        self.population, self.store, self.run_path = population, store, Path(run_path)

    def program(self, program_id: int) -> ProgramView:
        """A program with its search-seed outcomes (without the per-step trace)."""
        meta = self.population.meta[program_id]
        outcomes = []
        for seed in self.population.splits.search:
            data = self.store.outcome(meta.origin, Split.SEARCH, seed)
            if data is not None:
                outcomes.append(EpisodeOutcome.from_dict(data))
        return ProgramView(
            id=program_id,
            source=program_file(self.run_path, program_id).read_text(),
            strategy=meta.strategy,
            family=meta.family,
            island=meta.island,
            score=self.population.score(program_id, Split.SEARCH),
            outcomes=tuple(outcomes),
        )

    def previous(self, program_id: int) -> ProgramView | None:
        """The program's own parent, for regression notes (none for founders and copies)."""
        meta = self.population.meta[program_id]
        if not meta.parent_ids or meta.is_copy or meta.kind == Kind.FOUNDER:
            return None
        return self.program(meta.parent_ids[0])

    def lineage(self, program_id: int, limit: int = LINEAGE_LIMIT) -> tuple[LineageEntry, ...]:
        """Every attempt made from this program and its ancestors, oldest first (the last `limit`),
        each compared with its parent on the search seeds the child ran."""
        population = self.population
        ancestors = set(population.ancestry(program_id))
        search_seeds = len(population.splits.search)
        entries = []
        for child in sorted(population.meta.values(), key=lambda m: m.id):
            if not child.parent_ids or child.parent_ids[0] not in ancestors or child.is_copy:
                continue
            ran = sorted(population.results(child.id, Split.SEARCH))
            parent = score_on(population.results(child.parent_ids[0], Split.SEARCH), ran)
            mine = score_on(population.results(child.id, Split.SEARCH), ran)
            change = mine.rate - parent.rate if ran and parent.n == len(ran) else None
            entries.append(
                LineageEntry(
                    child.id,
                    child.parent_ids[0],
                    child.kind,
                    child.strategy,
                    child.diagnosis,
                    child.confidence,
                    change,
                    child.status,
                    child.id in ancestors,
                    seeds_compared=len(ran),
                    search_seeds=search_seeds,
                )
            )
        return tuple(entries[-limit:])

    def tabu(self, islands: Sequence[Island]) -> tuple[TabuEntry, ...]:
        """Every strategy tried on the run, on every island, with its best confirmed score and
        whether a program with it still lives on an island (restarts do not erase what was tried)."""
        population = self.population
        alive = {p for island in islands for p in island.members}
        tried: dict[tuple[int, str, str], list[int]] = {}
        for meta in sorted(population.meta.values(), key=lambda m: m.id):
            if meta.is_copy or not population.results(meta.id, Split.SEARCH):
                continue
            tried.setdefault((meta.island, meta.family, meta.strategy), []).append(meta.id)
        entries = []
        for (island, family, strategy), programs in tried.items():
            best = population.best_of(programs)
            living = any(population.meta[m].origin in programs for m in alive)  # itself, a migrant or a reseed
            entries.append(TabuEntry(island, family, strategy, population.confirmed(best), alive=living))
        return tuple(sorted(entries, key=lambda e: (e.island, e.family, e.strategy)))
