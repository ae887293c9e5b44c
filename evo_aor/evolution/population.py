"""Every program of a run and every seed result, as plain data: what the run's decisions read.

A copy (a migrant, a reseeded founder) shares its original's episodes: results are kept per origin,
and every score of a copy is its origin's.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from evo_aor.evolution.islands import Island
from evo_aor.evolution.scoring import Score, SeedResult, descriptor, score_on
from evo_aor.evolution.splits import SeedSplits
from evo_aor.vocab import COPY_KINDS, Kind, Split


@dataclass
class ProgramMeta:
    """What a run keeps in memory about one program."""

    id: int
    island: int
    parent_ids: list[int]
    origin: int  # the program whose episodes this one shares (itself unless a copy)
    code_hash: str
    strategy: str
    family: str
    kind: str
    status: str
    migrant: bool
    length: int  # characters of source (shorter programs are favoured as parents)
    diagnosis: tuple[str, ...] = ()
    confidence: float | None = None

    @property
    def is_copy(self) -> bool:
        return self.kind in COPY_KINDS


@dataclass
class Population:
    """The programs and their results; `score`, `confirmed` and friends are what selection compares."""

    splits: SeedSplits
    meta: dict[int, ProgramMeta] = field(default_factory=dict)
    _results: dict[int, dict[str, dict[int, SeedResult]]] = field(default_factory=dict)

    def add(self, program: ProgramMeta) -> None:
        self.meta[program.id] = program

    def record(self, origin: int, split: str, seed: int, result: SeedResult) -> None:
        self._results.setdefault(origin, {}).setdefault(split, {})[seed] = result

    def results(self, program_id: int, split: str) -> dict[int, SeedResult]:
        return self._results.get(self.meta[program_id].origin, {}).get(split, {})

    def score(self, program_id: int, split: str) -> Score:
        """The score on that split's seeds (those run so far)."""
        return score_on(self.results(program_id, split), self.splits.of(split))

    def confirmed(self, program_id: int) -> Score:
        """Search and selection evidence together: what admission compares."""
        search, selection = self.results(program_id, Split.SEARCH), self.results(program_id, Split.SELECTION)
        return Score.of([*search.values(), *selection.values()])

    def descriptor(self, program_id: int) -> str:
        return descriptor(self.meta[program_id].family, self.results(program_id, Split.SEARCH).values())

    def holder_of(self, code_hash: str) -> int | None:
        """The first program (not a copy) with this normalised code."""
        return next((p for p, m in self.meta.items() if m.code_hash == code_hash and not m.is_copy), None)

    def island_holds(self, island: Island, program_id: int) -> bool:
        code_hash = self.meta[program_id].code_hash
        return any(self.meta[m].code_hash == code_hash for m in island.members)

    def children(self) -> int:
        """Programs a mutator proposed (whatever became of them)."""
        return sum(1 for m in self.meta.values() if m.kind != Kind.FOUNDER and not m.is_copy)

    def children_of_island(self, island: int) -> int:
        return sum(1 for m in self.meta.values() if m.island == island and m.kind != Kind.FOUNDER and not m.is_copy)

    def founders(self) -> dict[str, int]:
        """Strategy family -> its founder."""
        return {m.family: p for p, m in self.meta.items() if m.kind == Kind.FOUNDER}

    def best_founder(self) -> int | None:
        scored = [p for p, m in self.meta.items() if m.kind == Kind.FOUNDER and self.results(p, Split.SEARCH)]
        return max(scored, key=lambda p: self.confirmed(p).admission_key) if scored else None

    def best_of(self, programs: Iterable[int]) -> int | None:
        """The program with the best confirmed evidence (Wilson lower bound, then tie-breaks)."""
        programs = list(programs)
        return max(programs, key=lambda p: self.confirmed(p).admission_key) if programs else None

    def ancestry(self, program_id: int) -> list[int]:
        """The program and its first parents back to a founder or a copy, newest first."""
        chain = [program_id]
        while True:
            meta = self.meta[chain[-1]]
            if not meta.parent_ids or meta.kind == Kind.FOUNDER or meta.is_copy:
                return chain
            chain.append(meta.parent_ids[0])
