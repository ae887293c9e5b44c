"""The search loop: proposals overlap evaluation, every result is persisted as it lands.

Each turn it starts the proposals that may start (their evidence episodes first), submits episodes
to free workers, and handles whatever finished: an episode result moves its candidate along the
pipeline; a proposal becomes a child, or is dropped and counted. The engine thread alone touches
the database; every decision is written together with the state snapshot, so a resume continues
exactly where a kill left off. Where each decision lives: `pipeline` (stages), `policy` (islands),
`budget`, `decisions` (carrying them out), `views` (what a mutator sees).
"""

from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, Future, wait
from pathlib import Path

from evo_aor import syntax
from evo_aor.analysis.live import LiveView
from evo_aor.errors import SandboxRefused
from evo_aor.evolution import budget, pipeline, policy
from evo_aor.evolution.decisions import Decisions
from evo_aor.evolution.episodes import EpisodeScheduler
from evo_aor.evolution.islands import Island, SamplingConfig
from evo_aor.evolution.pipeline import Candidate
from evo_aor.evolution.population import Population
from evo_aor.evolution.proposals import Proposals
from evo_aor.evolution.records import ProgramRecords
from evo_aor.evolution.reporting import RunReporter
from evo_aor.evolution.scoring import SeedResult
from evo_aor.evolution.splits import SeedSplits
from evo_aor.evolution.state import STATE_KEY, RunState
from evo_aor.evolution.summary import Summary
from evo_aor.evolution.views import Views
from evo_aor.mutators.base import MutationContext, Mutator, MutatorFatal, Proposal
from evo_aor.program import Program
from evo_aor.runs.rundir import RunDirectory
from evo_aor.sim.episode_config import episode_config_for
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.vocab import Event, FailureMode, Kind, Role, Split, Stage, Status
from evo_aor.workers.pool import EpisodePool

FAILURES_TO_STOP = 3  # proposals in a row that failed for the same reason stop the run


class Engine:
    """Runs one search to its budget; `run()` returns the Summary."""

    def __init__(self, run: RunDirectory, mutator: Mutator, pool: EpisodePool, founders: list[Path], view: LiveView):
        self.run_dir, self.db = run, run.db
        self.config = config = run.config.effective()
        self.mutator, self.view, self.founder_files = mutator, view, founders
        self.population = Population(SeedSplits.for_config(config))
        self.records = ProgramRecords(run, self.population)
        self.views = Views(self.population, self.db, run.path)
        # One candidate and synchronous proposals with one worker: the run is then deterministic.
        self.sequential = config.workers == 1
        self.slots = config.proposals_in_flight if mutator.concurrent else 1
        self.proposals = Proposals(mutator, self.sequential, self.slots)
        watchdog_s = config.watchdog_s or max(300.0, config.policy_load_limit_s + 60.0)
        self.episodes = EpisodeScheduler(
            pool, config.task, episode_config_for(config), run.path, self._source, self.db.add_event, watchdog_s
        )
        self.sampling = SamplingConfig(
            config.selection, config.temperature, config.temperature_period, config.archive_parent_probability
        )
        self.state = RunState([])
        self.decisions = Decisions(config, self.state, self.population, self.records, mutator)
        self.reporter = RunReporter(
            config, run, self.state, self.population, self.episodes, bool(mutator.calls_per_proposal)
        )
        self.stop_reason: str | None = None
        self.failed: str | None = None
        self.recent_failures: list[str | None] = []  # the latest proposals' failure categories

    # -- the run ------------------------------------------------------------------------------

    def run(self) -> Summary:
        self._restore() if self.db.get_state(STATE_KEY) is not None else self._found_islands()
        self.view.start(
            self.config, self.mutator.name, self.run_dir.path, self.db.last_event_id(), self.reporter.progress()
        )
        try:
            self._loop()
        except KeyboardInterrupt:
            self.stop_reason = "interrupted; resume with --resume"
            self.db.add_event(Event.STOP, self.stop_reason)
            raise
        finally:
            self.proposals.close()
        if self.config.budget and not self.population.children() and self.failed is None:
            dropped = [e["message"] for e in self.db.events() if e["kind"] in (Event.DROPPED, Event.REJECTION)]
            self._fail(
                "no child was made: " + (dropped[-1] if dropped else f"the run stopped first ({self.stop_reason})")
            )
        summary = self.reporter.summary(self.stop_reason, self.failed)
        self.view.finish(summary, self.db.events_after(self.view.last_event))
        return summary

    def _loop(self) -> None:
        while True:
            self._start_proposals()
            self._submit_episodes()
            if not self.episodes.running and not self.proposals.in_flight():
                if self.state.candidates:
                    # Work remains but none can be submitted: only the episode budget stops that.
                    self._stop_unfinished()
                    continue
                if not self.state.finals_started and not self.failed:
                    with self.db.transaction():
                        self.decisions.start_finals()
                        self._save_state()
                    continue
                return
            futures = list(self.episodes.running) + list(self.proposals.running)
            done, _ = wait(futures, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in done:
                if future in self.episodes.running:
                    self._on_episode(future)
                else:
                    self._on_proposal(future)
            self.episodes.watchdog()
            self.view.tick(self.reporter.progress(), self.db.events_after(self.view.last_event))

    # -- founding, restoring, the snapshot ------------------------------------------------------

    def _found_islands(self) -> None:
        founders = [(Program.from_file(path), Path(path).stem) for path in self.founder_files]
        with self.db.transaction():
            self.decisions.found_islands(founders)
            self._save_state()

    def _restore(self) -> None:
        for row in self.db.programs():
            self.records.remember(row)
        for e in self.db.evaluations():
            self.population.record(
                e.program_id, e.split, e.seed, SeedResult(e.success, e.steps, e.best_staged_reward, e.failure_mode)
            )
        self.state = self.decisions.state = self.reporter.state = RunState.from_dict(self.db.get_state(STATE_KEY))
        for candidate in self.state.candidates.values():
            pipeline.fill_queue(candidate, self.population, self.config.cascade_seeds)
        self.db.add_event(Event.RESUME, f"resumed with {len(self.state.candidates)} candidate(s) in flight")

    def _save_state(self) -> None:
        self.db.put_state(STATE_KEY, self.state.to_dict())
        self.db.record_islands(
            self.state.islands, self.population.best_of(i.best for i in self.state.islands if i.best)
        )

    # -- proposals ----------------------------------------------------------------------------

    def _start_proposals(self) -> None:
        while self._may_propose():
            self.proposals.start(self._context(self._next_island()))

    def _may_propose(self) -> bool:
        if self.stop_reason or self.state.finals_started:
            return False
        if any(c.role == Role.FOUNDER for c in self.state.candidates.values()) or self.state.pending_copies:
            return False  # islands are not founded until their founders are scored
        spent, calls_per_proposal = self._spent(), self.mutator.calls_per_proposal
        reason = budget.exhausted(self.config, spent, calls_per_proposal, self.slots)
        if reason:
            self._stop(reason)
            return False
        if budget.empty_share(self.config, spent, calls_per_proposal, self.slots):
            return False  # those in flight hold the rest: wait for what they give back
        proposing = len(self.proposals.in_flight())
        in_flight = proposing + len(self.state.children_in_flight())
        if self.sequential or not self.mutator.overlap:
            return in_flight == 0
        return proposing < self.slots and in_flight < self.config.workers + 1

    def _spent(self) -> budget.Spent:
        held = tuple(c.budget for c in self.proposals.in_flight())
        return budget.Spent(
            self.state.counters["proposals"],
            self.reporter.episodes_used(),
            self.db.count("calls"),
            self.db.total_cost(),
            held,
        )

    def _next_island(self) -> Island:
        busy = [c.island for c in self.proposals.in_flight()]
        busy += [self.population.meta[c.program_id].island for c in self.state.children_in_flight()]
        return policy.next_island(self.state.islands, busy)

    def _context(self, island: Island) -> MutationContext:
        seed, config = self.config.seed, self.config
        rng = policy.rng_for(seed, "parent", island.index, island.generation)
        parent = policy.choose_parent(island, self.population, self.sampling, rng, config.arm)
        explore, one_island = island.index in self.state.explore_next, config.arm != "islands"
        kind = policy.choose_kind(
            island, self.state.islands, self.mutator.kinds, explore, config.stagnation_generations, one_island, rng
        )
        independent = config.arm == "independent"  # every child asked alike: no memory of the others
        partner = policy.choose_partner(island, self.state.islands, parent, rng) if kind == Kind.CROSSOVER else None
        return MutationContext(
            task=config.task,
            kind=kind,
            island=island.index,
            generation=island.generation,
            parent=self.views.program(parent),
            partner=self.views.program(partner) if partner is not None else None,
            previous=None if independent else self.views.previous(parent),
            lineage=() if independent else self.views.lineage(parent),
            tabu=() if independent else self.views.tabu(self.state.islands),
            stagnation=island.stagnation,
            island_best=self.population.confirmed(island.best) if island.best is not None else None,
            run_dir=self.run_dir.path,
            budget=budget.share(config, self._spent(), self.mutator.calls_per_proposal, self.slots),
        )

    def _on_proposal(self, future: Future) -> None:
        context, result = self.proposals.collect(future)
        proposal = result if isinstance(result, Proposal) else self._mutator_error(context, result)
        island = self.state.islands[context.island]
        self.state.explore_next.discard(context.island)
        with self.db.transaction():
            self.state.counters["proposals"] += 1
            program_id = self.records.add_proposal(proposal, context)
            if program_id is not None and self.population.meta[program_id].status == Status.EVALUATING:
                self.decisions.enqueue(Candidate(program_id, Role.CHILD, Stage.CASCADE, proposal=proposal))
            if program_id is None or self.population.meta[program_id].status != Status.EVALUATING:
                island.generation += 1
                status = self.population.meta[program_id].status if program_id else "dropped"
                island.last_mutation = f"{proposal.kind}: {status}"
                self.mutator.feedback(proposal, None, context.parent.score)
                self.decisions.after_generation(island)
            self._save_state()
        self._check_failures(proposal)

    def _mutator_error(self, context: MutationContext, error: Exception) -> Proposal:
        """The proposal a mutator's exception stands for; the traceback goes to the events and log."""
        line = " ".join(f"{type(error).__name__}: {error}".split())[:300]
        self.db.add_event(
            Event.MUTATOR_ERROR,
            f"{context.kind} proposal raised {line}",
            context.island,
            context.parent.id,
            traceback=syntax.format_exception(error),
        )
        if isinstance(error, MutatorFatal):
            self._fail(" ".join(str(error).split()))
        return Proposal(
            None, context.kind, self.mutator.name, reason=f"mutator failed: {line}", failure=type(error).__name__
        )

    def _check_failures(self, proposal: Proposal) -> None:
        """Stop the run when its latest proposals all failed for one reason, or the budget cannot pay."""
        if proposal.over_budget == "cost_usd":
            return self._stop(f"max-cost-usd {self.config.max_cost_usd:g} reached: {proposal.reason}")
        if proposal.over_budget == "llm_calls":
            return self._stop(f"max-llm-calls {self.config.max_llm_calls} reached")
        self.recent_failures = (self.recent_failures + [proposal.failure])[-FAILURES_TO_STOP:]
        latest = set(self.recent_failures)
        if len(self.recent_failures) == FAILURES_TO_STOP and len(latest) == 1 and None not in latest:
            self._fail(f"{FAILURES_TO_STOP} proposals in a row failed ({proposal.failure}): {proposal.reason}")

    def _fail(self, reason: str) -> None:
        """The run cannot go on: no more proposals, no finals; it ends with this reason and exit code 1."""
        if self.failed is None:
            self.failed = reason
            self.db.add_event(Event.FAILED, reason)
            self._stop(f"failed: {reason}")

    def _stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
            self.db.add_event(Event.BUDGET, reason)

    # -- episodes -----------------------------------------------------------------------------

    def _submit_episodes(self) -> None:
        capacity = self.config.workers + (0 if self.sequential else 1)
        for preparing in list(self.proposals.preparing):  # first: a proposal (maybe an LLM call) waits on them
            while preparing.queued and len(self.episodes.running) < capacity:
                if self._episode_budget_left() <= 0:
                    return self.proposals.go_without_queued(preparing)
                self.episodes.submit(preparing.context.parent.id, Split.EVIDENCE, preparing.queued.pop(0))
        for candidate in sorted(self.state.candidates.values(), key=pipeline.priority):
            while candidate.queued and len(self.episodes.running) < capacity:
                if candidate.split != Split.HELD_OUT and self._episode_budget_left() <= 0:
                    return
                seed = candidate.queued.pop(0)
                self.episodes.submit(candidate.program_id, candidate.split, seed)
                candidate.running.add(seed)

    def _episode_budget_left(self) -> float:
        return (
            float("inf")
            if self.config.max_episodes is None
            else self.config.max_episodes - self.reporter.episodes_used()
        )

    def _on_episode(self, future: Future) -> None:
        collected = self.episodes.collect(future)
        if collected is None:
            return  # lost with its worker: it runs again
        episode, outcome = collected
        if outcome.failure_mode == FailureMode.SANDBOX:  # no program ran: stop as after a kill; a resume re-runs it
            raise SandboxRefused([f"sandbox: worker process {outcome.worker_pid}: {outcome.failure}"], outcome.failure)
        if episode.split == Split.EVIDENCE:
            self.state.counters["extra_episodes"] += 1
            self._save_state()
            return self.proposals.evidence(episode.program_id, episode.seed, outcome)
        self._record_episode(episode.program_id, episode.split, outcome)

    def _record_episode(self, program_id: int, split: str, outcome: EpisodeOutcome) -> None:
        candidate = self.state.candidates.get(program_id)
        with self.db.transaction():
            origin = self.population.meta[program_id].origin
            if self.db.add_evaluation(origin, split, outcome):
                self.population.record(origin, split, outcome.seed, SeedResult.of(outcome))
            if candidate is not None:
                candidate.running.discard(outcome.seed)
                if outcome.failure_mode == FailureMode.REJECTED and candidate.role == Role.CHILD:
                    # It cannot even start (this is its smoke test): its other seeds are not worth running.
                    candidate.rejected, candidate.queued = outcome.failure, []
                if candidate.done:
                    self.decisions.reject(candidate) if candidate.rejected else self.decisions.advance(candidate)
            self._save_state()

    def _stop_unfinished(self) -> None:
        self._stop(self.stop_reason or f"max-episodes {self.config.max_episodes} reached")
        with self.db.transaction():
            self.decisions.finish_unfinished()
            self._save_state()

    def _source(self, program_id: int) -> str:
        return self.run_dir.program_path(program_id).read_text()
