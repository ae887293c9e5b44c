"""Programs written down: a new program's database row and source file, a proposal's calls and child,
copies of programs, and the population's in-memory view of every row."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from evo_aor.evolution.population import Population, ProgramMeta
from evo_aor.mutators.base import MutationContext, Proposal
from evo_aor.program import Program
from evo_aor.runs.rundir import RunDirectory
from evo_aor.sandbox.validate import ValidationError
from evo_aor.vocab import Event, Kind, Status


class ProgramRecords:
    """Adds programs to a run (database row, source file, population) and updates their status."""

    def __init__(self, run: RunDirectory, population: Population):
        self.run, self.db, self.population = run, run.db, population

    def add(
        self,
        program: Program,
        *,
        island: int,
        parents: list[int],
        kind: str,
        mutator: str,
        family: str,
        origin: int | None,
        status: str,
        strategy: str | None = None,
        diagnosis: Iterable[str] = (),
        confidence: float | None = None,
        reason: str | None = None,
        migrant: bool = False,
    ) -> int:
        # A program's generation: how many children its island had been given before it (founders: 0).
        generation = 0 if kind == Kind.FOUNDER else 1 + self.population.children_of_island(island)
        program_id = self.db.add_program(
            parent_ids=parents,
            origin_id=origin,
            island=island,
            generation=generation,
            code_hash=program.code_hash,
            strategy=strategy or program.strategy,
            family=family,
            mutation_kind=kind,
            mutator=mutator,
            status=status,
            reason=reason,
            migrant=int(migrant),
            diagnosis=list(diagnosis) or None,
            confidence=confidence,
        )
        path = self.run.program_path(program_id)
        path.write_text(program.source)
        self.db.update_program(program_id, path=str(path))
        self.remember(self.db.program(program_id))
        return program_id

    def add_proposal(self, proposal: Proposal, context: MutationContext) -> int | None:
        """A proposal's calls and child: the child's id (its status EVALUATING unless it duplicates a
        program), or None when there is no child (dropped, or rejected by validation)."""
        calls = [
            self.db.add_call(island=context.island, parent_id=context.parent.id, **call) for call in proposal.calls
        ]
        if proposal.source is None:
            self.db.add_event(
                Event.DROPPED, f"{proposal.kind} proposal dropped: {proposal.reason}", context.island, context.parent.id
            )
            return None
        try:
            program = Program(proposal.source)
        except ValidationError as error:
            self.db.add_event(Event.REJECTION, f"child rejected: {error}", context.island, context.parent.id)
            return None
        duplicate = self.population.holder_of(program.code_hash)
        program_id = self.add(
            program,
            island=context.island,
            parents=[context.parent.id] + ([context.partner.id] if context.partner else []),
            kind=proposal.kind,
            mutator=proposal.mutator,
            family=proposal.family or self.population.meta[context.parent.id].family,
            origin=None,
            status=Status.DUPLICATE if duplicate is not None else Status.EVALUATING,
            strategy=proposal.strategy,
            diagnosis=proposal.diagnosis,
            confidence=proposal.confidence,
            reason=proposal.reason,
        )
        self.db.link_calls(calls, program_id)
        if duplicate is not None:
            message = f"child {program_id} duplicates program {duplicate}; not evaluated"
            self.db.add_event(Event.DUPLICATE, message, context.island, program_id)
        return program_id

    def copy(self, program_id: int, island: int, kind: str, migrant: bool = False) -> int:
        """A copy of a program on another island (a migrant) or the same one (a reseed)."""
        meta = self.population.meta[program_id]
        return self.add(
            Program(self.run.program_path(program_id).read_text()),
            island=island,
            parents=[program_id],
            kind=kind,
            mutator="engine",
            family=meta.family,
            origin=meta.origin,
            status=Status.EVALUATED,
            strategy=meta.strategy,
            migrant=migrant,
        )

    def set_status(self, program_id: int, status: str, reason: str | None = None) -> None:
        self.population.meta[program_id].status = status
        fields = {"status": status} | ({"reason": reason} if reason is not None else {})
        self.db.update_program(program_id, **fields)

    def remember(self, row) -> None:
        """A database row into the population."""
        path = Path(row["path"]) if row["path"] else self.run.program_path(row["id"])
        self.population.add(
            ProgramMeta(
                id=row["id"],
                island=row["island"],
                parent_ids=json.loads(row["parent_ids"]),
                origin=row["origin_id"] if row["origin_id"] is not None else row["id"],
                code_hash=row["code_hash"],
                strategy=row["strategy"],
                family=row["family"],
                kind=row["mutation_kind"],
                status=row["status"],
                migrant=bool(row["migrant"]),
                length=len(path.read_text()) if path.exists() else 0,
                diagnosis=tuple(json.loads(row["diagnosis"])) if row["diagnosis"] else (),
                confidence=row["confidence"],
            )
        )
