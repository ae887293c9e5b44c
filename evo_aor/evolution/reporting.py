"""What a running search reports, read from its parts: `progress()` each tick of the live view,
`summary()` at the end. It only reads the engine's state, population, store and episode scheduler."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from evo_aor.config import SearchConfig
from evo_aor.evolution.episodes import EpisodeScheduler
from evo_aor.evolution.population import Population
from evo_aor.evolution.state import RunState
from evo_aor.evolution.summary import Progress, Summary, island_row
from evo_aor.runs.rundir import RunDirectory
from evo_aor.vocab import Split


@dataclass
class RunReporter:
    """Counts and summaries of one session of a run (`state` is rebound on a resume)."""

    config: SearchConfig
    run_dir: RunDirectory
    state: RunState
    population: Population
    episodes: EpisodeScheduler
    calls_llm: bool  # the mutator calls an LLM: report its calls, tokens and cost
    started: float = field(default_factory=time.monotonic)

    def episodes_used(self) -> int:
        """Search, selection and evidence episodes, running ones included (what max-episodes counts)."""
        counted = self.run_dir.db.count("evaluations", "split != 'held_out'")
        return counted + self.episodes.counted() + self.state.counters["extra_episodes"]

    def utilisation(self) -> float | None:
        """Share of the workers' time spent in episodes since this session started; None if none ran."""
        if not self.episodes.busy_s:
            return None
        return self.episodes.busy_s / max((time.monotonic() - self.started) * self.config.workers, 1e-9)

    def progress(self) -> Progress:
        db, state = self.run_dir.db, self.state
        held_out = None
        if state.finals_started:
            done = db.count("evaluations", "split = 'held_out'")
            left = sum(len(c.queued) + len(c.running) for c in state.candidates.values() if c.split == Split.HELD_OUT)
            held_out = (done, done + left)
        return Progress(
            candidates=state.counters["proposals"],
            budget=self.config.budget,
            episodes=self.episodes_used(),
            elapsed_s=time.monotonic() - self.started,
            utilisation=self.utilisation(),
            saved_by_cascade=state.counters["saved_by_cascade"],
            islands=[island_row(i, self.population) for i in state.islands],
            children=self.population.children(),
            llm=db.call_totals() if self.calls_llm else None,
            held_out=held_out,
        )

    def summary(self, stop_reason: str | None, failed: str | None) -> Summary:
        db, population, state = self.run_dir.db, self.population, self.state
        held_out = {
            p: population.score(p, Split.HELD_OUT) for p in population.meta if population.results(p, Split.HELD_OUT)
        }
        best = population.best_of(i.best for i in state.islands if i.best is not None)
        llm = db.call_totals() | {"by_kind": db.prompt_sizes()} if self.calls_llm else {}
        return Summary(
            run_dir=self.run_dir.path,
            stop_reason=stop_reason or "done",
            best_program=best,
            best_path=self.run_dir.program_path(best) if best is not None else None,
            held_out=held_out,
            islands=[island_row(i, population) for i in state.islands],
            candidates=state.counters["proposals"],
            episodes=self.episodes_used(),
            saved_by_cascade=state.counters["saved_by_cascade"],
            utilisation=self.utilisation(),
            founder_best=population.best_founder(),
            children=population.children(),
            failed=failed,
            llm=llm,
            weaker_sandbox=dict(self.episodes.weaker_sandbox),
        )
