"""Founds the islands and carries out what a finished stage means: a candidate's next stage or its end, what a decided
program does to its island, and migration, restarts and periodic resets after each generation.

The choices are the pipeline's and the policy's (pure functions); this writes them down: program
statuses, events, copies of programs. Callers hold the database transaction.
"""

from __future__ import annotations

from collections.abc import Iterable

from evo_aor.config import SearchConfig
from evo_aor.evolution import pipeline, policy
from evo_aor.evolution.islands import Island, plan_migrations, stagnant, worse_half
from evo_aor.evolution.pipeline import Candidate
from evo_aor.evolution.population import Population
from evo_aor.evolution.records import ProgramRecords
from evo_aor.evolution.state import RunState
from evo_aor.mutators.base import Mutator
from evo_aor.program import Program
from evo_aor.vocab import Event, Kind, Role, Split, Stage, Status


class Decisions:
    """Applies decisions to the run's state and records them."""

    def __init__(
        self, config: SearchConfig, state: RunState, population: Population, records: ProgramRecords, mutator: Mutator
    ):
        self.config, self.state, self.population, self.records, self.mutator = (
            config,
            state,
            population,
            records,
            mutator,
        )
        self.db = records.db

    # -- founding -----------------------------------------------------------------------------

    def found_islands(self, founders: list[tuple[Program, str]]) -> None:
        """The islands and their first programs: seed program k (a program and its family) on island
        k mod islands, cycled until every island has one; a program already placed is a reseed of the
        first copy, placed once its founder is scored."""
        first_by_hash: dict[str, int] = {}
        self.state.islands[:] = [Island(i) for i in range(self.config.islands)]
        for slot in range(max(self.config.islands, len(founders))):
            (program, family), island = founders[slot % len(founders)], slot % self.config.islands
            origin = first_by_hash.get(program.code_hash)
            program_id = self.records.add(
                program,
                island=island,
                parents=[],
                kind=Kind.FOUNDER if origin is None else Kind.RESEED,
                mutator="seed",
                family=family,
                origin=origin,
                status=Status.EVALUATING if origin is None else Status.EVALUATED,
            )
            if origin is None:
                first_by_hash[program.code_hash] = program_id
                self.enqueue(Candidate(program_id, Role.FOUNDER, Stage.SEARCH))
            else:
                self.state.pending_copies.append((program_id, island))
        self.db.add_event(Event.START, f"founded {self.config.islands} island(s) from {len(founders)} seed program(s)")

    # -- candidates ---------------------------------------------------------------------------

    def enqueue(self, candidate: Candidate) -> None:
        pipeline.fill_queue(candidate, self.population, self.config.cascade_seeds)
        self.state.candidates[candidate.program_id] = candidate

    def advance(self, candidate: Candidate) -> None:
        """The candidate's stage is done: start the next one or finish it."""
        island = self.state.islands[self.population.meta[candidate.program_id].island]
        decision = pipeline.after_stage(candidate, self.population, island, self.config)
        match decision:
            case pipeline.FinalScored():
                self._finish(candidate, Status.EVALUATED)
            case pipeline.FounderScored():
                self._finish(candidate, Status.EVALUATED)
                self.admit(candidate.program_id, confirmed=True)
                self._place_pending_copies()
            case pipeline.NextStage(stage=stage):
                candidate.stage = stage
                pipeline.fill_queue(candidate, self.population, self.config.cascade_seeds)
                if not candidate.queued:  # a copy's or duplicate's evidence may already be complete
                    self.advance(candidate)
            case pipeline.CascadeStopped(target=target):
                config = self.config
                self.state.counters["saved_by_cascade"] += config.search_seeds - config.cascade_seeds
                self._event(
                    Event.CASCADE_STOP,
                    f"child {candidate.program_id} cannot reach its parent's {target}/{config.search_seeds}; "
                    f"stopped after {config.cascade_seeds} seeds",
                    island.index,
                    candidate.program_id,
                )
                self.decide_child(candidate, stopped=True)
            case pipeline.ChildDecided():
                self.decide_child(candidate, stopped=False)

    def reject(self, candidate: Candidate) -> None:
        """The child could not even start (its smoke step failed): decided, and marked rejected."""
        island = self.population.meta[candidate.program_id].island
        self._event(
            Event.REJECTION,
            f"child {candidate.program_id} rejected: {candidate.rejected}",
            island,
            candidate.program_id,
        )
        self.decide_child(candidate, stopped=True)
        self.records.set_status(candidate.program_id, Status.REJECTED, reason=candidate.rejected)

    def decide_child(self, candidate: Candidate, stopped: bool) -> None:
        program_id = candidate.program_id
        meta = self.population.meta[program_id]
        island = self.state.islands[meta.island]
        child, parent = (
            self.population.score(program_id, Split.SEARCH),
            self.population.score(meta.parent_ids[0], Split.SEARCH),
        )
        if candidate.proposal is not None:
            self.mutator.feedback(candidate.proposal, child, parent)
        self._finish(candidate, Status.STOPPED if stopped else Status.EVALUATED)
        island.generation += 1
        island.last_mutation = f"{meta.kind}: {child.text()} vs parent {parent.text()}"
        if not stopped:
            island.members.append(program_id)
            self.admit(program_id, confirmed=bool(self.population.results(program_id, Split.SELECTION)))
        self.after_generation(island)

    def finish_unfinished(self) -> None:
        """The episode budget ran out mid-evaluation: decide what is left on the evidence it has."""
        for candidate in list(self.state.candidates.values()):
            if candidate.role == Role.CHILD:
                self.decide_child(candidate, stopped=True)
            elif candidate.role == Role.FOUNDER:
                self._finish(candidate, Status.STOPPED)
                self.admit(candidate.program_id, confirmed=True)
            else:
                self._finish(candidate, Status.STOPPED)

    def _finish(self, candidate: Candidate, status: str) -> None:
        self.state.candidates.pop(candidate.program_id, None)
        self.records.set_status(candidate.program_id, status)

    # -- islands ------------------------------------------------------------------------------

    def admit(self, program_id: int, confirmed: bool) -> None:
        island = self.state.islands[self.population.meta[program_id].island]
        ok = confirmed or not self.config.selection_seeds
        self._notes(policy.admit(island, program_id, self.population, self.config.arm != "islands", ok))

    def after_generation(self, island: Island) -> None:
        """Migration, restarts and periodic resets, checked after every decided generation."""
        if self.config.arm != "islands":
            return
        counters, generation = self.state.counters, policy.mean_generation(self.state.islands)
        if policy.due(generation, self.config.migration_every, counters.get("last_migration", 0)):
            counters["last_migration"] = generation
            self._migrate()
        for stuck in stagnant([island], self.config.stagnation_generations):
            self._restart(stuck, "stagnated")
        if policy.due(generation, self.config.periodic_reset_every, counters.get("last_reset", 0)):
            counters["last_reset"] = generation
            self._periodic_reset(generation)

    def _migrate(self) -> None:
        islands, population = self.state.islands, self.population
        moves, skipped = plan_migrations(
            islands, lambda p: population.meta[p].migrant, lambda target, p: population.island_holds(islands[target], p)
        )
        for move in skipped:
            self._event(
                Event.MIGRATION_SKIPPED,
                f"island {move.source_island} -> {move.target_island}: "
                f"target already holds program {move.program_id}'s code",
                move.target_island,
                move.program_id,
            )
        for move in moves:
            copy = self.records.copy(move.program_id, move.target_island, Kind.MIGRATION, migrant=True)
            self.state.counters["migrations"] += 1
            self._event(
                Event.MIGRATION,
                f"program {move.program_id} {population.confirmed(move.program_id).text()} "
                f"migrates island {move.source_island} -> {move.target_island} as {copy}",
                move.target_island,
                copy,
                source=move.program_id,
            )
            self.admit(copy, confirmed=True)

    def _restart(self, island: Island, why: str) -> None:
        rng = policy.rng_for(self.config.seed, "restart", island.index, island.generation)
        seed_program = policy.reseed_founder(island, self.state.islands, self.population, rng)
        island.reset()
        self.state.counters["restarts"] += 1
        copy = self.records.copy(seed_program, island.index, Kind.RESEED)
        self.admit(copy, confirmed=True)
        if self.config.restart_mode == "explore" and Kind.EXPLORE in self.mutator.kinds:
            self.state.explore_next.add(island.index)
        self._event(
            Event.RESTART,
            f"island {island.index} {why}: reseeded with {self.population.meta[copy].family} "
            f"(program {seed_program})"
            + (", next proposal explores" if island.index in self.state.explore_next else ""),
            island.index,
            copy,
        )

    def _periodic_reset(self, generation: int) -> None:
        islands = self.state.islands
        rng = policy.rng_for(self.config.seed, "reset", 0, generation)
        losers = worse_half(
            islands, {i.best: self.population.confirmed(i.best) for i in islands if i.best is not None}, rng
        )
        survivors = [i for i in islands if i not in losers and i.best is not None]
        for island in losers:
            if not survivors:
                return
            donor = survivors[int(rng.integers(len(survivors)))]
            island.reset()
            self.state.counters["restarts"] += 1
            copy = self.records.copy(donor.best, island.index, Kind.RESEED)
            self.admit(copy, confirmed=True)
            self._event(
                Event.RESTART,
                f"periodic reset: island {island.index} reseeded with island {donor.index}'s best "
                f"(program {donor.best})",
                island.index,
                copy,
            )

    def _place_pending_copies(self) -> None:
        """Founder copies (more islands than seed programs) join once their original is scored."""
        waiting = []
        for program_id, island in self.state.pending_copies:
            if self.population.meta[self.population.meta[program_id].origin].status == Status.EVALUATED:
                self.admit(program_id, confirmed=True)
            else:
                waiting.append((program_id, island))
        self.state.pending_copies = waiting

    # -- finals -------------------------------------------------------------------------------

    def start_finals(self) -> None:
        """Score the island bests and the best founder on the held-out seeds, once."""
        self.state.finals_started = True
        finals = {self.population.meta[i.best].origin for i in self.state.islands if i.best is not None}
        founder = self.population.best_founder()
        if founder is not None:
            finals.add(founder)
        for program_id in sorted(finals):
            if self.config.held_out_seeds:
                self.enqueue(Candidate(program_id, Role.FINAL, Stage.HELD_OUT))

    # -- records ------------------------------------------------------------------------------

    def _notes(self, notes: Iterable[policy.Note]) -> None:
        for note in notes:
            self._event(note.event, note.message, note.island, note.program_id, **note.detail)

    def _event(
        self, kind: str, message: str, island: int | None = None, program_id: int | None = None, **detail
    ) -> None:
        self.db.add_event(kind, message, island, program_id, **detail)
