"""What the user sees while a search runs, and the plain-text log kept beside the database.

Events (new bests, migrations, restarts, rejections, budget) are printed as they happen; every few
seconds a status block shows each island's best with its interval, generation, stagnation and last
mutation, plus episodes per second, worker utilisation and an ETA.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TextIO

from evo_aor.sandbox.layers import weaker_text


class LiveView:
    def __init__(self, log_path: Path, stream: TextIO = sys.stderr, interval_s: float = 10.0, quiet: bool = False):
        self.log = log_path.open("a", encoding="utf-8")
        self.stream = stream
        self.interval_s = interval_s
        self.quiet = quiet
        self._last_event = 0
        self._last_status = 0.0
        self._episodes_at_start = 0

    def say(self, line: str, log_only: str = "") -> None:
        """Print `line` and log it; `log_only` (a traceback, say) goes to the log file alone."""
        stamp = time.strftime("%H:%M:%S")
        self.log.write(f"{stamp} {line}\n{log_only}")
        self.log.flush()
        if not self.quiet:
            print(f"[{stamp}] {line}", file=self.stream, flush=True)

    def start(self, engine) -> None:
        config = engine.config
        self._episodes_at_start = engine._episodes_used()
        self._last_event = max((row["id"] for row in engine.db.events()), default=0) - 1
        arm = "single lineage" if config.single_lineage else f"{config.islands} islands"
        self.say(
            f"search {config.task}: {arm}, mutator {engine.mutator.name}, budget {config.budget} candidates, "
            f"{config.workers} worker(s), run {engine.run_dir.path}"
        )
        self._events(engine)

    def tick(self, engine) -> None:
        self._events(engine)
        now = time.monotonic()
        if now - self._last_status >= self.interval_s:
            self._last_status = now
            for line in self.status_lines(engine):
                self.say(line)

    def status_lines(self, engine) -> list[str]:
        elapsed = max(time.monotonic() - engine.started, 1e-9)
        episodes = engine._episodes_used() - self._episodes_at_start
        rate = episodes / elapsed
        done = engine.counters["proposals"]
        budget = engine.config.budget
        eta = ""
        if done and rate > 0 and done < budget:
            per_candidate = max(episodes, 1) / max(done, 1)
            eta = f", ETA {((budget - done) * per_candidate / rate) / 60:.1f} min"
        lines = [
            f"candidates {done}/{budget}, episodes {engine._episodes_used()} ({rate:.2f}/s), "
            f"{busy_text(engine.utilisation())}, cascade saved {engine.counters['saved_by_cascade']}{eta}"
        ]
        if engine.mutator.calls_per_proposal:
            lines.append("LLM: " + llm_text(engine.db.call_totals(), engine._children()))
        if engine.finals_started:
            done, total = engine.held_out_progress()
            lines.append(f"held-out: {done}/{total} episodes of the final programs")
        for island in engine.islands:
            row = engine.island_row(island)
            lines.append(
                f"  island {row['island']}: best {row['best']} {row['score']}, gen {row['generation']}, "
                f"stagnant {row['stagnation']}, {row['members']} programs, families {','.join(row['families'])}, "
                f"last {row['last_mutation'] or '-'}"
            )
        return lines

    def _events(self, engine) -> None:
        for row in engine.db.events():
            if row["id"] > self._last_event:
                self._last_event = row["id"]
                detail = json.loads(row["detail"] or "{}")
                self.say(f"{row['kind']}: {row['message']}", detail.get("traceback", ""))

    def finish(self, summary) -> None:
        self.say(f"stopped: {summary.stop_reason}")
        for line in summary_lines(summary):
            self.say(line)
        self.log.close()


def busy_text(utilisation: float | None) -> str:
    return "no episodes this session" if utilisation is None else f"workers {utilisation:.0%} busy"


def llm_text(totals: dict, children: int) -> str:
    """Calls, tokens and cost of the LLM so far, and per child made."""
    text = (
        f"{totals['calls']} call(s), {totals['input_tokens']:,} input tokens "
        f"(+{totals['cache_read_tokens']:,} cache read, +{totals['cache_write_tokens']:,} cache write), "
        f"{totals['output_tokens']:,} output, ${totals['cost_usd']:.4f}"
    )
    if children:
        text += f" (${totals['cost_usd'] / children:.4f} and {totals['calls'] / children:.1f} call(s) per child)"
    return text


def summary_lines(summary) -> list[str]:
    lines = [
        f"{summary.candidates} candidates, {summary.episodes} search/selection episodes, "
        f"{summary.saved_by_cascade} saved by the cascade, {busy_text(summary.utilisation)}"
    ]
    if summary.llm:
        lines.append("LLM: " + llm_text(summary.llm, summary.children))
    if summary.weaker_sandbox:
        lines.append(f"sandbox: {weaker_text(summary.weaker_sandbox)} (--allow-weaker-sandbox)")
    if summary.best_program is not None:
        held = summary.held_out.get(summary.best_program)
        held_text = held.text() if held else "not scored"
        lines.append(f"best program {summary.best_program}: {summary.best_path} held-out {held_text}")
    if summary.founder_best is not None and summary.founder_best in summary.held_out:
        lines.append(
            f"best seed program {summary.founder_best}: held-out {summary.held_out[summary.founder_best].text()}"
        )
    lines.append(f"{'island':>6}  {'best':>5}  {'confirmed':<16}  {'gen':>4}  {'restarts':>8}  families")
    for row in summary.islands:
        lines.append(
            f"{row['island']:>6}  {row['best'] if row['best'] is not None else '-':>5}  {row['score']:<16}  "
            f"{row['generation']:>4}  {row['restarts']:>8}  {','.join(row['families'])}"
        )
    return lines
