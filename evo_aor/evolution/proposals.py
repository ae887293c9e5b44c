"""Proposals in flight: each first waits for its evidence episodes (run by the engine on the
workers), then goes to the mutator, in a thread when the mutator is slow (an API) and runs beside
evaluation. The mutator gets only the plain-data context. Episodes are deterministic, so the evidence
of a parent and seed already run this session is reused (the AOR loop asks about the same parent
until a child beats it; best of N always asks about the founder)."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

from evo_aor.mutators.base import MutationContext, Mutator, Proposal
from evo_aor.sim.outcome import EpisodeOutcome


@dataclass
class Preparing:
    """A proposal waiting for its evidence episodes: the parent re-run with key frames."""

    context: MutationContext
    seeds: list[int]
    queued: list[int]
    outcomes: dict[int, EpisodeOutcome] = field(default_factory=dict)

    @property
    def ready(self) -> bool:
        return not self.queued and all(seed in self.outcomes for seed in self.seeds)


class Proposals:
    """The proposals started and not yet recorded."""

    def __init__(self, mutator: Mutator, sequential: bool, slots: int):
        self.mutator, self.sequential, self.slots = mutator, sequential, slots
        self.preparing: list[Preparing] = []
        self.running: dict[Future, MutationContext] = {}
        self._evidence: dict[tuple[int, int], EpisodeOutcome] = {}  # (parent, seed) -> its re-run
        self._threads = ThreadPoolExecutor(max_workers=slots, thread_name_prefix="propose")

    def in_flight(self) -> list[MutationContext]:
        return [p.context for p in self.preparing] + list(self.running.values())

    def start(self, context: MutationContext) -> Preparing:
        """A new proposal; the evidence seeds it needs are queued on it for the engine to run."""
        seeds = list(self.mutator.evidence_seeds(context))
        known = {s: self._evidence[(context.parent.id, s)] for s in seeds if (context.parent.id, s) in self._evidence}
        preparing = Preparing(context, seeds, queued=[s for s in seeds if s not in known], outcomes=known)
        self.preparing.append(preparing)
        self.launch_ready()
        return preparing

    def evidence(self, program_id: int, seed: int, outcome: EpisodeOutcome) -> None:
        """An evidence episode is back: the first proposal on that parent still missing it takes it."""
        self._evidence[(program_id, seed)] = outcome
        for preparing in self.preparing:
            wanted = seed in preparing.seeds and seed not in preparing.outcomes
            if preparing.context.parent.id == program_id and wanted:
                preparing.outcomes[seed] = outcome
                break
        self.launch_ready()

    def go_without_queued(self, preparing: Preparing) -> None:
        """The episode budget ran out: the proposal goes ahead with the evidence it has."""
        preparing.seeds = [s for s in preparing.seeds if s not in preparing.queued]
        preparing.queued = []
        self.launch_ready()

    def launch_ready(self) -> None:
        for preparing in [p for p in self.preparing if p.ready]:
            self.preparing.remove(preparing)
            self._launch(replace(preparing.context, evidence=tuple(preparing.outcomes[s] for s in preparing.seeds)))

    def _launch(self, context: MutationContext) -> None:
        if self.mutator.concurrent and not self.sequential:
            future = self._threads.submit(self.mutator.propose, context)
        else:
            future = Future()
            try:
                future.set_result(self.mutator.propose(context))
            except Exception as error:  # a mutator bug must not take the run down
                future.set_exception(error)
        self.running[future] = context

    def collect(self, future: Future) -> tuple[MutationContext, Proposal | Exception]:
        context = self.running.pop(future)
        try:
            return context, future.result()
        except Exception as error:
            return context, error

    def close(self) -> None:
        self._threads.shutdown(wait=False, cancel_futures=True)
