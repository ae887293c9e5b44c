"""The island evolution engine: proposals overlap evaluation, every result is persisted as it lands.

A candidate moves through stages, each a set of seeded episodes:
  founders: search -> selection -> decided
  children: cascade (first k search seeds) -> search (the rest, only if the child can still reach
            its parent's score) -> selection (only if it could become the island best or take an
            archive cell) -> decided
  finals:   held_out (scored once at the end; never shown to a mutator)
Episodes run on the pool's workers while the mutator (possibly in threads) makes the next
proposals. A proposal first has its evidence episodes (the parent re-run with key frames on the
seeds the mutator asks for) run on the workers like any other episode; then it gets a context of
plain data, its budget share included, and may run in a thread. The engine thread alone touches the
database (its connection refuses other threads); every decision is written together with the state
snapshot, so a resume continues exactly where a kill left off.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from evo_aor.config import SearchConfig
from evo_aor.episode import episode_config_for
from evo_aor.errors import SandboxRefused
from evo_aor.islands import (
    Island,
    SamplingConfig,
    archive_improves,
    choose_reseed,
    is_new_best,
    plan_migrations,
    sample_parent,
    stagnant,
    worse_half,
)
from evo_aor.live import LiveView
from evo_aor.mutators.base import (
    LineageEntry,
    MutationContext,
    Mutator,
    MutatorFatal,
    ProgramView,
    Proposal,
    ProposalBudget,
    TabuEntry,
)
from evo_aor.outcome import EpisodeOutcome
from evo_aor.program import Program
from evo_aor.rundir import RunDirectory, program_frames_dir
from evo_aor.sandbox.validate import ValidationError
from evo_aor.scoring import Score, SeedResult, can_still_reach, descriptor, score_on
from evo_aor.workers import EpisodeJob, EpisodePool

SPLITS = ("search", "selection", "held_out")
COPY_KINDS = ("migration", "reseed")


@dataclass(frozen=True)
class SeedSplits:
    """Disjoint seed ranges of a run: search (every candidate), selection (re-evaluation before
    admission), held-out (final programs only)."""

    search: tuple[int, ...]
    selection: tuple[int, ...]
    held_out: tuple[int, ...]

    @classmethod
    def for_config(cls, config: SearchConfig) -> SeedSplits:
        base = 10_000 + 1_000_000 * config.seed
        return cls(
            search=tuple(range(base, base + config.search_seeds)),
            selection=tuple(range(base + 100_000, base + 100_000 + config.selection_seeds)),
            held_out=tuple(range(base + 500_000, base + 500_000 + config.held_out_seeds)),
        )

    def of(self, split: str) -> tuple[int, ...]:
        return getattr(self, split)


@dataclass
class ProgramMeta:
    """What the engine keeps in memory about every program of the run."""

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
    length: int
    diagnosis: tuple[str, ...] = ()
    confidence: float | None = None


@dataclass
class Candidate:
    """A program being evaluated: the stage it is in and the seeds of that stage still to run."""

    program_id: int
    role: str  # founder | child | final
    stage: str  # cascade | search | selection | held_out
    queued: list[int] = field(default_factory=list)
    running: set[int] = field(default_factory=set)
    proposal: Proposal | None = None
    rejected: str | None = None  # why it failed to start, once one of its episodes says so

    @property
    def split(self) -> str:
        return "search" if self.stage == "cascade" else self.stage

    def to_dict(self) -> dict:
        return {"program_id": self.program_id, "role": self.role, "stage": self.stage}


@dataclass
class Preparing:
    """A proposal waiting for its evidence episodes: the parent re-run with key frames."""

    context: MutationContext
    seeds: list[int]
    queued: list[int]
    outcomes: dict[int, EpisodeOutcome] = field(default_factory=dict)


EVIDENCE = "evidence"  # the split name of an evidence episode while it runs (never stored)
FAILURES_TO_STOP = 3  # proposals in a row that failed for the same reason stop the run


@dataclass(frozen=True)
class RunningEpisode:
    program_id: int
    split: str
    seed: int
    submitted: float
    attempt: int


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
    llm: dict = field(default_factory=dict)  # calls, tokens and cost of the whole run (RunDatabase.call_totals)
    weaker_sandbox: dict = field(default_factory=dict)  # layers this session's episodes went without, by choice


class Engine:
    """Runs one search to its budget; `run()` returns the Summary."""

    def __init__(self, run: RunDirectory, mutator: Mutator, pool: EpisodePool, founders: list[Path], view: LiveView):
        self.run_dir, self.db = run, run.db
        self.config = run.config.effective()
        self.mutator, self.pool, self.view = mutator, pool, view
        self.founder_files = founders
        self.splits = SeedSplits.for_config(self.config)
        self.episode_config = episode_config_for(self.config)
        self.sampling = SamplingConfig(
            method=self.config.selection,
            temperature=self.config.temperature,
            temperature_period=self.config.temperature_period,
            archive_probability=self.config.archive_parent_probability,
        )
        # One candidate and synchronous proposals with one worker: the run is then deterministic.
        self.sequential = self.config.workers == 1
        self.meta: dict[int, ProgramMeta] = {}
        self.results: dict[int, dict[str, dict[int, SeedResult]]] = {}
        self.islands: list[Island] = []
        self.candidates: dict[int, Candidate] = {}
        self.running: dict[Future, RunningEpisode] = {}
        self.preparing: list[Preparing] = []
        self.evidence_running: dict[Future, Preparing] = {}
        self.proposals: dict[Future, MutationContext] = {}
        self.threads = ThreadPoolExecutor(max_workers=self.config.proposals_in_flight, thread_name_prefix="propose")
        self.counters = {"proposals": 0, "saved_by_cascade": 0, "extra_episodes": 0, "migrations": 0, "restarts": 0}
        self.explore_next: set[int] = set()
        self._pending_copies: list[tuple[int, int]] = []  # founder copies waiting for their original's score
        self.busy_s = 0.0
        self.started = time.monotonic()
        self.stop_reason: str | None = None
        self.failed: str | None = None
        self.recent_failures: list[str | None] = []  # the latest proposals' failure categories
        self.finals_started = False
        self.weaker_sandbox: dict[str, str] = {}  # accepted missing layers, as the episodes reported them

    # == the run ===============================================================================

    def run(self) -> Summary:
        if self.db.get_state("engine") is None:
            self._found_islands()
        else:
            self._restore()
        self.view.start(self)
        try:
            self._loop()
        except KeyboardInterrupt:
            self.stop_reason = "interrupted; resume with --resume"
            self.db.add_event("stop", self.stop_reason)
            raise
        finally:
            self.threads.shutdown(wait=False, cancel_futures=True)
        if self.config.budget and not self._children() and self.failed is None:
            dropped = [row["message"] for row in self.db.events() if row["kind"] in ("dropped", "rejection")]
            why = dropped[-1] if dropped else f"the run stopped first ({self.stop_reason})"
            self._fail(f"no child was made: {why}")
        summary = self._summary()
        self.view.finish(summary)
        return summary

    def _loop(self) -> None:
        while True:
            self._start_proposals()
            self._submit_episodes()
            if not self.running and not self.proposals and not self.preparing:
                if self.candidates:
                    # Work remains but none can be submitted: only the episode budget stops that.
                    self._stop_unfinished()
                    continue
                if not self.finals_started and not self.failed:
                    self._start_finals()
                    continue
                return
            futures = list(self.running) + list(self.proposals)
            done, _ = wait(futures, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in done:
                if future in self.running:
                    self._on_episode(future)
                else:
                    self._on_proposal(future)
            self._watchdog()
            self.view.tick(self)

    # == founding and restoring ===================================================================

    def _found_islands(self) -> None:
        first_by_hash: dict[str, int] = {}
        founders = [Program.from_file(path) for path in self.founder_files]
        with self.db.transaction():
            self.islands = [Island(i) for i in range(self.config.islands)]
            for slot in range(max(self.config.islands, len(founders))):
                program = founders[slot % len(founders)]
                island = slot % self.config.islands
                family = Path(self.founder_files[slot % len(founders)]).stem
                origin = first_by_hash.get(program.code_hash)
                program_id = self._add_program(
                    program,
                    island=island,
                    parents=[],
                    kind="founder" if origin is None else "reseed",
                    mutator="seed",
                    family=family,
                    origin=origin,
                    status="evaluating" if origin is None else "evaluated",
                )
                if origin is None:
                    first_by_hash[program.code_hash] = program_id
                    self._enqueue(Candidate(program_id, "founder", "search"))
                else:
                    self._pending_copies.append((program_id, island))
            self.db.add_event("start", f"founded {self.config.islands} island(s) from {len(founders)} seed program(s)")
            self._save_state()

    def _restore(self) -> None:
        for row in self.db.programs():
            self._remember(row)
        for evaluation in self.db.evaluations():
            self._result(
                evaluation.program_id,
                evaluation.split,
                evaluation.seed,
                SeedResult(
                    evaluation.success, evaluation.steps, evaluation.best_staged_reward, evaluation.failure_mode
                ),
            )
        state = self.db.get_state("engine")
        self.islands = [Island.from_dict(data) for data in state["islands"]]
        self.counters.update(state["counters"])
        self.explore_next = set(state.get("explore_next", []))
        self._pending_copies = [tuple(pair) for pair in state.get("pending_copies", [])]
        self.finals_started = state.get("finals_started", False)
        for data in state["candidates"]:
            candidate = Candidate(data["program_id"], data["role"], data["stage"])
            self._fill_stage_queue(candidate)
            self.candidates[candidate.program_id] = candidate
        self.db.add_event("resume", f"resumed with {len(self.candidates)} candidate(s) in flight")

    def _save_state(self) -> None:
        self.db.put_state(
            "engine",
            {
                "islands": [island.to_dict() for island in self.islands],
                "counters": self.counters,
                "candidates": [c.to_dict() for c in self.candidates.values()],
                "explore_next": sorted(self.explore_next),
                "pending_copies": self._pending_copies,
                "finals_started": self.finals_started,
            },
        )

    # == proposals ==============================================================================

    def _start_proposals(self) -> None:
        while self._may_propose():
            context = self._context(self._next_island())
            seeds = list(self.mutator.evidence_seeds(context))
            preparing = Preparing(context, seeds, queued=list(seeds))
            self.preparing.append(preparing)
            if not seeds:
                self._launch(preparing)

    def _launch(self, preparing: Preparing) -> None:
        """Hand a prepared context to the mutator: in a thread if it is slow, else right here."""
        self.preparing.remove(preparing)
        context = replace(preparing.context, evidence=tuple(preparing.outcomes[s] for s in preparing.seeds))
        if self.mutator.concurrent and not self.sequential:
            future = self.threads.submit(self.mutator.propose, context)
        else:
            future = Future()
            try:
                future.set_result(self.mutator.propose(context))
            except Exception as error:  # a mutator bug must not take the run down
                future.set_exception(error)
        self.proposals[future] = context

    def _in_flight(self) -> list[MutationContext]:
        """Contexts of the proposals started and not yet recorded (preparing or proposing)."""
        return [p.context for p in self.preparing] + list(self.proposals.values())

    def _may_propose(self) -> bool:
        if self.stop_reason or self.finals_started:
            return False
        if any(c.role == "founder" for c in self.candidates.values()) or self._pending_copies:
            return False  # islands are not founded until their founders are scored
        reason = self._budget_reached()
        if reason:
            self._stop(reason)
            return False
        proposing = len(self._in_flight())
        in_flight = proposing + sum(c.role == "child" for c in self.candidates.values())
        if self.sequential or not self.mutator.overlap:
            return in_flight == 0
        return proposing < self._proposal_slots() and in_flight < self.config.workers + 1

    def _proposal_slots(self) -> int:
        return self.config.proposals_in_flight if self.mutator.concurrent else 1

    def _budget_reached(self) -> str | None:
        """Why no proposal may start now and none ever will again (None: one may, or it may once the
        proposals in flight are recorded and give back the budget they did not use)."""
        config = self.config
        if self.counters["proposals"] + len(self._in_flight()) >= config.budget:
            return f"budget of {config.budget} candidates reached"
        if config.max_episodes is not None and self._episodes_used() >= config.max_episodes:
            return f"max-episodes {config.max_episodes} reached"
        budget = self._budget_share()
        if budget.llm_calls == 0 or (budget.cost_usd is not None and budget.cost_usd <= 0):
            if self._in_flight():
                return None  # wait: they may leave some of their share unused
            if budget.llm_calls == 0:
                return f"max-llm-calls {config.max_llm_calls} reached"
            return f"max-cost-usd {config.max_cost_usd:g} reached"
        return None

    def _budget_share(self) -> ProposalBudget:
        """What the next proposal may spend: the run's limits less what was spent and what the
        proposals in flight hold. Calls: as many as one proposal makes, at most; cost: an equal share
        of what is left among the proposal slots still free."""
        if not self.mutator.calls_per_proposal:
            return ProposalBudget()
        config, held = self.config, [c.budget for c in self._in_flight()]
        calls = cost = None
        if config.max_llm_calls is not None:
            left = config.max_llm_calls - self.db.count("calls") - sum(b.llm_calls or 0 for b in held)
            calls = max(0, min(left, self.mutator.calls_per_proposal))
        if config.max_cost_usd is not None:
            left = config.max_cost_usd - self.db.total_cost() - sum(b.cost_usd or 0.0 for b in held)
            cost = max(0.0, left) / max(1, self._proposal_slots() - len(held))
        return ProposalBudget(llm_calls=calls, cost_usd=cost)

    def _episodes_used(self) -> int:
        counted = self.db.count("evaluations", "split != 'held_out'")
        running = sum(1 for r in self.running.values() if r.split != "held_out")
        return counted + running + self.counters["extra_episodes"]

    def _next_island(self) -> Island:
        """Round-robin: the island with the fewest children decided or in flight goes next."""
        in_flight = [context.island for context in self._in_flight()]
        in_flight += [self.meta[c.program_id].island for c in self.candidates.values() if c.role == "child"]
        return min(self.islands, key=lambda island: (island.generation + in_flight.count(island.index), island.index))

    def _rng(self, purpose: str, island: int, generation: int) -> np.random.Generator:
        """Decisions draw from generators keyed by what they decide, so a resume repeats them."""
        return np.random.default_rng([self.config.seed, island, generation, sum(map(ord, purpose))])

    def _context(self, island: Island) -> MutationContext:
        rng = self._rng("parent", island.index, island.generation)
        search = {m: self._score(m, "search") for m in island.members}
        if self.config.single_lineage or island.best is None:
            parent_id = island.best if island.best is not None else max(search, key=lambda m: search[m].key)
        else:
            lengths = {m: self.meta[m].length for m in island.members}
            parent_id = sample_parent(island, search, lengths, rng, self.sampling)
        kind = self._kind(island, rng)
        partner = self._partner(island, parent_id, rng) if kind == "crossover" else None
        return MutationContext(
            task=self.config.task,
            kind=kind,
            island=island.index,
            generation=island.generation,
            parent=self._view(parent_id),
            partner=self._view(partner) if partner is not None else None,
            previous=self._previous(parent_id),
            lineage=self._lineage(parent_id),
            tabu=self._tabu(),
            stagnation=island.stagnation,
            island_best=self._confirmed(island.best) if island.best is not None else None,
            run_dir=self.run_dir.path,
            budget=self._budget_share(),
        )

    def _kind(self, island: Island, rng: np.random.Generator) -> str:
        if self.mutator.name == "tune":
            return "tune"
        if island.index in self.explore_next or (
            not self.config.single_lineage and island.stagnation >= max(2, self.config.stagnation_generations // 2)
        ):
            return "explore"
        others = [p for other in self.islands if other.index != island.index for p in [other.best] if p is not None]
        if others and not self.config.single_lineage and rng.random() < 0.15:
            return "crossover"
        return "reflect"

    def _partner(self, island: Island, parent_id: int, rng: np.random.Generator) -> int | None:
        pool = [other.best for other in self.islands if other.index != island.index and other.best is not None]
        pool += [p for p in island.archive.values() if p != parent_id]
        return int(pool[rng.integers(len(pool))]) if pool else None

    def _on_proposal(self, future: Future) -> None:
        context = self.proposals.pop(future)
        island = self.islands[context.island]
        try:
            proposal: Proposal = future.result()
        except Exception as error:  # a mutator bug must not take the run down: it is recorded, loudly
            proposal = self._mutator_error(context, error)
        self.explore_next.discard(context.island)
        with self.db.transaction():
            self.counters["proposals"] += 1
            program_id = self._record_proposal(proposal, context)
            if program_id is None or self.meta[program_id].status != "evaluating":
                island.generation += 1
                island.last_mutation = f"{proposal.kind}: {self.meta[program_id].status if program_id else 'dropped'}"
                self.mutator.feedback(proposal, None, context.parent.score)
                self._after_generation(island)
            self._save_state()
        self._check_failures(proposal)

    def _mutator_error(self, context: MutationContext, error: Exception) -> Proposal:
        """The proposal a mutator's exception stands for; the traceback goes to the events and log."""
        line = " ".join(f"{type(error).__name__}: {error}".split())[:300]
        self.db.add_event(
            "mutator_error",
            f"{context.kind} proposal raised {line}",
            context.island,
            context.parent.id,
            traceback="".join(traceback.format_exception(error)),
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
            self.db.add_event("failed", reason)
            self._stop(f"failed: {reason}")

    def _record_proposal(self, proposal: Proposal, context: MutationContext) -> int | None:
        """Store a proposal's calls and child; returns the child's id (None if there is no child)."""
        calls = [
            self.db.add_call(island=context.island, parent_id=context.parent.id, **call) for call in proposal.calls
        ]
        if proposal.source is None:
            self.db.add_event(
                "dropped", f"{proposal.kind} proposal dropped: {proposal.reason}", context.island, context.parent.id
            )
            return None
        try:
            program = Program(proposal.source)
        except ValidationError as error:
            self.db.add_event("rejection", f"child rejected: {error}", context.island, context.parent.id)
            return None
        duplicate = self._holder_of(program.code_hash)
        family = proposal.family or self.meta[context.parent.id].family
        program_id = self._add_program(
            program,
            island=context.island,
            parents=[context.parent.id] + ([context.partner.id] if context.partner else []),
            kind=proposal.kind,
            mutator=proposal.mutator,
            family=family,
            origin=None,
            status="duplicate" if duplicate is not None else "evaluating",
            strategy=proposal.strategy,
            diagnosis=proposal.diagnosis,
            confidence=proposal.confidence,
            reason=proposal.reason,
        )
        self.db.link_calls(calls, program_id)
        if duplicate is not None:
            self.db.add_event(
                "duplicate",
                f"child {program_id} duplicates program {duplicate}; not evaluated",
                context.island,
                program_id,
            )
            return program_id
        self._enqueue(Candidate(program_id, "child", "cascade", proposal=proposal))
        return program_id

    # == episodes ================================================================================

    def _enqueue(self, candidate: Candidate) -> None:
        self._fill_stage_queue(candidate)
        self.candidates[candidate.program_id] = candidate

    def _fill_stage_queue(self, candidate: Candidate) -> None:
        seeds = self._stage_seeds(candidate)
        done = self.results.get(self.meta[candidate.program_id].origin, {}).get(candidate.split, {})
        candidate.queued = [s for s in seeds if s not in done]
        candidate.running = set()

    def _stage_seeds(self, candidate: Candidate) -> list[int]:
        search = list(self.splits.search)
        if candidate.stage == "cascade":
            return search[: self.config.cascade_seeds]
        if candidate.stage == "search":
            return search if candidate.role != "child" else search[self.config.cascade_seeds :]
        return list(self.splits.of(candidate.stage))

    def _submit_episodes(self) -> None:
        capacity = self.config.workers + (0 if self.sequential else 1)
        for preparing in list(self.preparing):  # first: a proposal (maybe an LLM call) waits on them
            while preparing.queued and len(self.running) < capacity:
                if self._episode_budget_left() <= 0:  # the proposal goes ahead with what it has
                    preparing.seeds = [s for s in preparing.seeds if s not in preparing.queued]
                    preparing.queued = []
                    self._launch_ready()
                    return
                self._submit(preparing.context.parent.id, EVIDENCE, preparing.queued.pop(0), attempt=0)
        for candidate in sorted(self.candidates.values(), key=_priority):
            while candidate.queued and len(self.running) < capacity:
                if candidate.split != "held_out" and self._episode_budget_left() <= 0:
                    return
                seed = candidate.queued.pop(0)
                self._submit(candidate.program_id, candidate.split, seed, attempt=0)
                candidate.running.add(seed)

    def _episode_budget_left(self) -> float:
        if self.config.max_episodes is None:
            return float("inf")
        return self.config.max_episodes - self._episodes_used()

    def _submit(self, program_id: int, split: str, seed: int, attempt: int) -> None:
        source = self.run_dir.program_path(program_id).read_text()
        episode = RunningEpisode(program_id, split, seed, time.monotonic(), attempt)
        config, frames = self.episode_config, None
        if split == EVIDENCE:  # key frames and the per-step trace, for the mutator's prompt
            config = replace(config, record_trace=True)
            frames = str(program_frames_dir(self.run_dir.path, program_id))  # the pool writes them here
        job = EpisodeJob(source, self.config.task, seed, config, frames)
        self.running[self.pool.submit(job)] = episode

    def _on_evidence(self, episode: RunningEpisode, outcome: EpisodeOutcome) -> None:
        """An evidence episode is back: its proposal starts once all of them are."""
        self.counters["extra_episodes"] += 1
        self._save_state()
        for preparing in self.preparing:
            wanted = episode.seed in preparing.seeds and episode.seed not in preparing.outcomes
            if preparing.context.parent.id == episode.program_id and wanted:
                preparing.outcomes[episode.seed] = outcome
                break
        self._launch_ready()

    def _launch_ready(self) -> None:
        for preparing in list(self.preparing):
            if not preparing.queued and all(seed in preparing.outcomes for seed in preparing.seeds):
                self._launch(preparing)

    def _on_episode(self, future: Future) -> None:
        episode = self.running.pop(future)
        try:
            outcome: EpisodeOutcome = future.result()
        except Exception as error:  # the worker died (or the pool was restarted under it)
            reason = " ".join(str(error).split())[:200] or type(error).__name__
            self.db.add_event(
                "worker_lost",
                f"episode of program {episode.program_id} seed {episode.seed} lost "
                f"with its worker ({reason}); " + ("running it again" if episode.attempt == 0 else "a crash outcome"),
                program_id=episode.program_id,
            )
            if episode.attempt == 0:
                self._submit(episode.program_id, episode.split, episode.seed, attempt=1)
                return
            outcome = _lost_episode(self.config.task, episode.seed, f"worker died twice: {reason}", "crash")
        self.busy_s += outcome.wall_s
        self.weaker_sandbox.update(outcome.weaker_sandbox)
        if outcome.failure_mode == "sandbox":  # no program ran: stop as after a kill; a resume re-runs it
            raise SandboxRefused([f"sandbox: worker process {outcome.worker_pid}: {outcome.failure}"], outcome.failure)
        if episode.split == EVIDENCE:
            return self._on_evidence(episode, outcome)
        candidate = self.candidates.get(episode.program_id)
        with self.db.transaction():
            origin = self.meta[episode.program_id].origin
            if self.db.add_evaluation(origin, episode.split, outcome):
                self._result(origin, episode.split, episode.seed, _seed_result(outcome))
            if candidate is not None:
                candidate.running.discard(episode.seed)
                if outcome.failure_mode == "rejected" and candidate.role == "child":
                    # It cannot even start (this is its smoke test): its other seeds are not worth running.
                    candidate.rejected, candidate.queued = outcome.failure, []
                if not candidate.queued and not candidate.running:
                    self._reject(candidate) if candidate.rejected else self._advance(candidate)
            self._save_state()

    def _watchdog(self) -> None:
        """A job the pool has heard nothing from for `watchdog_s` is hung: its worker is killed and
        replaced, that episode fails as `timeout`, and every other episode lost with it is re-run."""
        limit = self.config.watchdog_s or max(300.0, self.config.policy_load_limit_s + 60.0)
        overdue = [future for future in self.running if self.pool.silent_for(future) > limit]
        if not overdue:
            return
        self.db.add_event("watchdog", f"{len(overdue)} episode(s) silent for over {limit:.0f} s; restarting workers")
        for future in self.pool.restart(overdue):
            episode = self.running.pop(future, None)  # killed with the hung one: run again, nothing lost
            if episode is not None:
                self._submit(episode.program_id, episode.split, episode.seed, episode.attempt)
        for future in overdue:
            episode = self.running.pop(future)
            failed: Future = Future()
            failed.set_result(_lost_episode(self.config.task, episode.seed, "worker hung; killed", "timeout"))
            self.running[failed] = episode

    # == stage transitions and decisions ======================================================================

    def _advance(self, candidate: Candidate) -> None:
        meta = self.meta[candidate.program_id]
        if candidate.role == "final":
            self._finish(candidate, "evaluated")
            return
        if candidate.role == "founder":
            if candidate.stage == "search" and self.config.selection_seeds:
                return self._next_stage(candidate, "selection")
            self._finish(candidate, "evaluated")
            self._admit(candidate.program_id, confirmed=True)
            self._place_pending_copies()
            return
        parent = meta.parent_ids[0]
        if candidate.stage == "cascade":
            target = self._score(parent, "search").successes
            if can_still_reach(self._results(candidate.program_id, "search"), list(self.splits.search), target):
                return self._next_stage(candidate, "search")
            self.counters["saved_by_cascade"] += self.config.search_seeds - self.config.cascade_seeds
            self.db.add_event(
                "cascade_stop",
                f"child {candidate.program_id} cannot reach its parent's "
                f"{target}/{self.config.search_seeds}; stopped after {self.config.cascade_seeds} seeds",
                meta.island,
                candidate.program_id,
            )
            return self._decide_child(candidate, stopped=True)
        if candidate.stage == "search" and self.config.selection_seeds and self._promising(candidate.program_id):
            return self._next_stage(candidate, "selection")
        self._decide_child(candidate, stopped=False)

    def _reject(self, candidate: Candidate) -> None:
        self.db.add_event(
            "rejection",
            f"child {candidate.program_id} rejected: {candidate.rejected}",
            self.meta[candidate.program_id].island,
            candidate.program_id,
        )
        self._decide_child(candidate, stopped=True)
        self.meta[candidate.program_id].status = "rejected"
        self.db.update_program(candidate.program_id, status="rejected", reason=candidate.rejected)

    def _next_stage(self, candidate: Candidate, stage: str) -> None:
        candidate.stage = stage
        self._fill_stage_queue(candidate)
        if not candidate.queued:  # a copy's or duplicate's evidence may already be complete
            self._advance(candidate)

    def _finish(self, candidate: Candidate, status: str) -> None:
        self.candidates.pop(candidate.program_id, None)
        self.meta[candidate.program_id].status = status
        self.db.update_program(candidate.program_id, status=status)

    def _promising(self, program_id: int) -> bool:
        """Worth re-evaluating: it could be the island's new best or take an archive cell."""
        meta = self.meta[program_id]
        island = self.islands[meta.island]
        score = self._score(program_id, "search")
        if score.successes == 0:
            return False
        # Equal success on the search seeds is a tie the selection seeds must settle, whatever the
        # tie-breaks say (a faster 16/16 may still fail more often elsewhere).
        best = self._score(island.best, "search") if island.best is not None else None
        if best is None or score.rate >= best.rate:
            return True
        if self.config.single_lineage:
            return False
        holder = island.archive.get(self._descriptor(program_id))
        return holder is None or score.rate > self._score(holder, "search").rate

    def _decide_child(self, candidate: Candidate, stopped: bool) -> None:
        program_id = candidate.program_id
        meta = self.meta[program_id]
        island = self.islands[meta.island]
        child, parent = self._score(program_id, "search"), self._score(meta.parent_ids[0], "search")
        if candidate.proposal is not None:
            self.mutator.feedback(candidate.proposal, child, parent)
        self._finish(candidate, "stopped" if stopped else "evaluated")
        island.generation += 1
        island.last_mutation = f"{meta.kind}: {child.text()} vs parent {parent.text()}"
        if not stopped:
            island.members.append(program_id)
            self._admit(program_id, confirmed=bool(self._results(program_id, "selection")))
        self._after_generation(island)

    def _admit(self, program_id: int, confirmed: bool) -> None:
        """Island best and archive cell, on confirmed (search + selection) evidence only."""
        meta = self.meta[program_id]
        island = self.islands[meta.island]
        if program_id not in island.members:
            island.members.append(program_id)
        if not confirmed and self.config.selection_seeds:
            return
        scores = {p: self._confirmed(p) for p in {program_id, island.best, *island.archive.values()} if p is not None}
        if is_new_best(island, scores[program_id], scores):
            previous = island.best
            island.best = program_id
            island.last_improvement = island.generation
            self.db.add_event(
                "new_best",
                f"island {island.index}: program {program_id} {scores[program_id].text()}"
                + (f" replaces {previous}" if previous is not None else ""),
                island.index,
                program_id,
            )
        descriptor = self._descriptor(program_id)
        if not self.config.single_lineage and archive_improves(island, descriptor, scores[program_id], scores):
            island.archive[descriptor] = program_id
            self.db.add_event(
                "archive",
                f"island {island.index}: program {program_id} holds cell {descriptor}",
                island.index,
                program_id,
            )

    def _after_generation(self, island: Island) -> None:
        """Migration, restarts and periodic resets, checked after every decided generation."""
        if self.config.single_lineage:
            return
        generation = sum(i.generation for i in self.islands) // len(self.islands)
        if (
            generation
            and generation % self.config.migration_every == 0
            and generation > self.counters.get("last_migration", 0)
        ):
            self.counters["last_migration"] = generation
            self._migrate()
        for stuck in stagnant([island], self.config.stagnation_generations):
            self._restart(stuck, "stagnated")
        every = self.config.periodic_reset_every
        if every and generation and generation % every == 0 and generation > self.counters.get("last_reset", 0):
            self.counters["last_reset"] = generation
            self._periodic_reset(generation)

    def _migrate(self) -> None:
        moves, skipped = plan_migrations(
            self.islands, lambda p: self.meta[p].migrant, lambda target, p: self._island_holds(target, p)
        )
        for move in skipped:
            self.db.add_event(
                "migration_skipped",
                f"island {move.source_island} -> {move.target_island}: "
                f"target already holds program {move.program_id}'s code",
                move.target_island,
                move.program_id,
            )
        for move in moves:
            copy = self._copy(move.program_id, move.target_island, "migration", migrant=True)
            self.counters["migrations"] += 1
            self.db.add_event(
                "migration",
                f"program {move.program_id} {self._confirmed(move.program_id).text()} "
                f"migrates island {move.source_island} -> {move.target_island} as {copy}",
                move.target_island,
                copy,
                source=move.program_id,
            )
            self._admit(copy, confirmed=True)

    def _restart(self, island: Island, why: str) -> None:
        founders = {self.meta[p].family: p for p in self.meta if self.meta[p].kind == "founder"}
        families = [{self.meta[p].family for p in other.members} for other in self.islands]
        rng = self._rng("restart", island.index, island.generation)
        seed_program = choose_reseed(island, founders, families, rng)
        island.reset()
        self.counters["restarts"] += 1
        copy = self._copy(seed_program, island.index, "reseed")
        self._admit(copy, confirmed=True)
        if self.config.restart_mode == "explore" and self.mutator.supports_explore:
            self.explore_next.add(island.index)
        self.db.add_event(
            "restart",
            f"island {island.index} {why}: reseeded with {self.meta[copy].family} "
            f"(program {seed_program})" + (", next proposal explores" if island.index in self.explore_next else ""),
            island.index,
            copy,
        )

    def _periodic_reset(self, generation: int) -> None:
        rng = self._rng("reset", 0, generation)
        losers = worse_half(
            self.islands, {i.best: self._confirmed(i.best) for i in self.islands if i.best is not None}, rng
        )
        survivors = [i for i in self.islands if i not in losers and i.best is not None]
        for island in losers:
            if not survivors:
                return
            donor = survivors[int(rng.integers(len(survivors)))]
            island.reset()
            self.counters["restarts"] += 1
            copy = self._copy(donor.best, island.index, "reseed")
            self._admit(copy, confirmed=True)
            self.db.add_event(
                "restart",
                f"periodic reset: island {island.index} reseeded with island "
                f"{donor.index}'s best (program {donor.best})",
                island.index,
                copy,
            )

    def _place_pending_copies(self) -> None:
        """Founder copies (more islands than seed programs) join once their original is scored."""
        waiting = []
        for program_id, island in self._pending_copies:
            if self.meta[self.meta[program_id].origin].status == "evaluated":
                self._admit(program_id, confirmed=True)
            else:
                waiting.append((program_id, island))
        self._pending_copies = waiting

    # == finals ==================================================================================

    def _start_finals(self) -> None:
        """Score the island bests and the best founder on the held-out seeds, once."""
        self.finals_started = True
        finals = {self.meta[i.best].origin for i in self.islands if i.best is not None}
        founder = self._best_founder()
        if founder is not None:
            finals.add(founder)
        with self.db.transaction():
            for program_id in sorted(finals):
                if self.config.held_out_seeds:
                    self._enqueue(Candidate(program_id, "final", "held_out"))
            self._save_state()

    def utilisation(self) -> float | None:
        """Share of the workers' time spent in episodes since this session started; None if none ran."""
        if not self.busy_s:
            return None
        return self.busy_s / max((time.monotonic() - self.started) * self.config.workers, 1e-9)

    def held_out_progress(self) -> tuple[int, int]:
        """Held-out episodes finished so far and in all, once the finals have started."""
        done = self.db.count("evaluations", "split = 'held_out'")
        left = sum(len(c.queued) + len(c.running) for c in self.candidates.values() if c.split == "held_out")
        return done, done + left

    def _stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
            self.db.add_event("budget", reason)

    def _stop_unfinished(self) -> None:
        """The episode budget ran out mid-evaluation: decide what is left on the evidence it has."""
        self._stop(self.stop_reason or f"max-episodes {self.config.max_episodes} reached")
        with self.db.transaction():
            for candidate in list(self.candidates.values()):
                if candidate.role == "child":
                    self._decide_child(candidate, stopped=True)
                elif candidate.role == "founder":
                    self._finish(candidate, "stopped")
                    self._admit(candidate.program_id, confirmed=True)
                else:
                    self._finish(candidate, "stopped")
            self._save_state()

    def _best_founder(self) -> int | None:
        founders = [p for p, m in self.meta.items() if m.kind == "founder" and self._results(p, "search")]
        return max(founders, key=lambda p: self._confirmed(p).admission_key) if founders else None

    def _summary(self) -> Summary:
        held_out = {p: self._score(p, "held_out") for p in self.meta if self._results(p, "held_out")}
        bests = [i.best for i in self.islands if i.best is not None]
        best = max(bests, key=lambda p: self._confirmed(p).admission_key) if bests else None
        return Summary(
            run_dir=self.run_dir.path,
            stop_reason=self.stop_reason or "done",
            best_program=best,
            best_path=self.run_dir.program_path(best) if best is not None else None,
            held_out={p: s for p, s in held_out.items()},
            islands=[self.island_row(i) for i in self.islands],
            candidates=self.counters["proposals"],
            episodes=self._episodes_used(),
            saved_by_cascade=self.counters["saved_by_cascade"],
            utilisation=self.utilisation(),
            founder_best=self._best_founder(),
            children=self._children(),
            failed=self.failed,
            llm=self.db.call_totals() if self.mutator.calls_per_proposal else {},
            weaker_sandbox=dict(self.weaker_sandbox),
        )

    def _children(self) -> int:
        return sum(1 for m in self.meta.values() if m.kind not in ("founder", *COPY_KINDS))

    # == views for mutators and the live view =======================================================

    def island_row(self, island: Island) -> dict:
        best = self._confirmed(island.best) if island.best is not None else None
        return {
            "island": island.index,
            "best": island.best,
            "score": best.text() if best else "-",
            "rate": best.rate if best else None,
            "generation": island.generation,
            "stagnation": island.stagnation,
            "members": len(island.members),
            "families": sorted({self.meta[p].family for p in island.members}),
            "archive": len(island.archive),
            "restarts": island.restarts,
            "last_mutation": island.last_mutation,
        }

    def _view(self, program_id: int) -> ProgramView:
        meta = self.meta[program_id]
        outcomes = []
        for seed in self.splits.search:
            data = self.db.outcome(meta.origin, "search", seed)
            if data is not None:
                outcomes.append(EpisodeOutcome.from_dict(data))
        return ProgramView(
            id=program_id,
            source=self.run_dir.program_path(program_id).read_text(),
            strategy=meta.strategy,
            family=meta.family,
            island=meta.island,
            score=self._score(program_id, "search"),
            outcomes=tuple(outcomes),
        )

    def _previous(self, program_id: int) -> ProgramView | None:
        meta = self.meta[program_id]
        if not meta.parent_ids or meta.kind in COPY_KINDS or meta.kind == "founder":
            return None
        return self._view(meta.parent_ids[0])

    def _lineage(self, program_id: int, limit: int = 12) -> tuple[LineageEntry, ...]:
        """Every attempt made from this program and its ancestors, oldest first (the last `limit`)."""
        chain = [program_id]
        while True:
            meta = self.meta[chain[-1]]
            if not meta.parent_ids or meta.kind in ("founder", *COPY_KINDS):
                break
            chain.append(meta.parent_ids[0])
        ancestors = set(chain)
        entries = []
        for child in sorted(self.meta.values(), key=lambda m: m.id):
            if not child.parent_ids or child.parent_ids[0] not in ancestors or child.kind in COPY_KINDS:
                continue
            evaluated = bool(self._results(child.id, "search"))
            change = (
                self._score(child.id, "search").rate - self._score(child.parent_ids[0], "search").rate
                if evaluated
                else None
            )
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
                )
            )
        return tuple(entries[-limit:])

    def _tabu(self) -> tuple[TabuEntry, ...]:
        best: dict[tuple[int, str], int] = {}
        for island in self.islands:
            for program_id in island.members:
                key = (island.index, self.meta[program_id].family)
                if key not in best or self._score(program_id, "search").key > self._score(best[key], "search").key:
                    best[key] = program_id
        return tuple(
            TabuEntry(island, family, self.meta[p].strategy, self._score(p, "search"))
            for (island, family), p in sorted(best.items())
        )

    # == bookkeeping ============================================================================

    def _add_program(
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
        generation = (
            0
            if kind == "founder"
            else 1 + sum(1 for m in self.meta.values() if m.island == island and m.kind not in ("founder", *COPY_KINDS))
        )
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
        path = self.run_dir.program_path(program_id)
        path.write_text(program.source)
        self.db.update_program(program_id, path=str(path))
        self._remember(self.db.program(program_id))
        return program_id

    def _copy(self, program_id: int, island: int, kind: str, migrant: bool = False) -> int:
        meta = self.meta[program_id]
        program = Program(self.run_dir.program_path(program_id).read_text())
        return self._add_program(
            program,
            island=island,
            parents=[program_id],
            kind=kind,
            mutator="engine",
            family=meta.family,
            origin=meta.origin,
            status="evaluated",
            strategy=meta.strategy,
            migrant=migrant,
        )

    def _remember(self, row) -> None:
        origin = row["origin_id"] if row["origin_id"] is not None else row["id"]
        path = Path(row["path"]) if row["path"] else self.run_dir.program_path(row["id"])
        self.meta[row["id"]] = ProgramMeta(
            id=row["id"],
            island=row["island"],
            parent_ids=json.loads(row["parent_ids"]),
            origin=origin,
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

    def _result(self, origin: int, split: str, seed: int, result: SeedResult) -> None:
        self.results.setdefault(origin, {}).setdefault(split, {})[seed] = result

    def _results(self, program_id: int, split: str) -> dict[int, SeedResult]:
        return self.results.get(self.meta[program_id].origin, {}).get(split, {})

    def _score(self, program_id: int, split: str) -> Score:
        return score_on(self._results(program_id, split), self.splits.of(split))

    def _confirmed(self, program_id: int) -> Score:
        """Search and selection evidence together: what admission compares."""
        results = list(self._results(program_id, "search").values()) + list(
            self._results(program_id, "selection").values()
        )
        return Score.of(results)

    def _descriptor(self, program_id: int) -> str:
        return descriptor(self.meta[program_id].family, self._results(program_id, "search").values())

    def _holder_of(self, code_hash: str) -> int | None:
        for program_id, meta in self.meta.items():
            if meta.code_hash == code_hash and meta.kind not in COPY_KINDS:
                return program_id
        return None

    def _island_holds(self, island: int, program_id: int) -> bool:
        code_hash = self.meta[program_id].code_hash
        return any(self.meta[m].code_hash == code_hash for m in self.islands[island].members)


def _priority(candidate: Candidate) -> tuple[int, int]:
    """Founders, then finals, then children, oldest first: finish what was started."""
    order = {"founder": 0, "final": 1, "child": 2}[candidate.role]
    return (order, candidate.program_id)


def _seed_result(outcome: EpisodeOutcome) -> SeedResult:
    return SeedResult(outcome.success, outcome.steps, outcome.best_staged_reward, outcome.failure_mode)


def _lost_episode(task: str, seed: int, reason: str, mode: str) -> EpisodeOutcome:
    return EpisodeOutcome(task=task, seed=seed, program_hash="", failure=reason, failure_mode=mode)
