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
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from evo_aor.evolution.summary import Progress

from evo_aor.sandbox.layers import weaker_text


class LiveView:
    """Prints and logs what the engine hands it: new events as they happen, a status block every
    `interval_s` seconds. It reads nothing of the engine's own."""

    def __init__(self, log_path: Path, stream: TextIO = sys.stderr, interval_s: float = 10.0, quiet: bool = False):
        self.log = log_path.open("a", encoding="utf-8")
        self.stream = stream
        self.interval_s = interval_s
        self.quiet = quiet
        self.last_event = 0  # the id of the last event shown
        self._last_status = 0.0
        self._episodes_at_start = 0

    def say(self, line: str, log_only: str = "") -> None:
        """Print `line` and log it; `log_only` (a traceback, say) goes to the log file alone."""
        stamp = time.strftime("%H:%M:%S")
        self.log.write(f"{stamp} {line}\n{log_only}")
        self.log.flush()
        if not self.quiet:
            print(f"[{stamp}] {line}", file=self.stream, flush=True)

    def start(self, config, mutator: str, run_path: Path, last_event: int, progress: Progress) -> None:
        """The run's header; events up to `last_event` (less the latest) count as shown."""
        self._episodes_at_start = progress.episodes
        self.last_event = max(last_event - 1, 0)
        arm = {"single": "single lineage", "independent": "independent (best of N)"}.get(config.arm)
        arm = arm or f"{config.islands} islands"
        self.say(
            f"search {config.task}: {arm}, mutator {mutator}, budget {config.budget} candidates, "
            f"{config.workers} worker(s), run {run_path}"
        )

    def tick(self, progress: Progress, events: list) -> None:
        self.events(events)
        now = time.monotonic()
        if now - self._last_status >= self.interval_s:
            self._last_status = now
            for line in self.status_lines(progress):
                self.say(line)

    def status_lines(self, progress: Progress) -> list[str]:
        rate = (progress.episodes - self._episodes_at_start) / max(progress.elapsed_s, 1e-9)
        done, budget = progress.candidates, progress.budget
        eta = ""
        if done and rate > 0 and done < budget:
            per_candidate = max(progress.episodes - self._episodes_at_start, 1) / max(done, 1)
            eta = f", ETA {((budget - done) * per_candidate / rate) / 60:.1f} min"
        lines = [
            f"candidates {done}/{budget}, episodes {progress.episodes} ({rate:.2f}/s), "
            f"{busy_text(progress.utilisation)}, cascade saved {progress.saved_by_cascade}{eta}"
        ]
        if progress.llm is not None:
            lines.append("LLM: " + llm_text(progress.llm, progress.children))
        if progress.held_out is not None:
            lines.append(f"held-out: {progress.held_out[0]}/{progress.held_out[1]} episodes of the final programs")
        for row in progress.islands:
            lines.append(
                f"  island {row['island']}: best {row['best']} {row['score']}, gen {row['generation']}, "
                f"stagnant {row['stagnation']}, {row['members']} programs, families {','.join(row['families'])}, "
                f"last {row['last_mutation'] or '-'}"
            )
        return lines

    def events(self, events: list) -> None:
        """Show events (rows of the events table, oldest first) not shown yet."""
        for row in events:
            if row["id"] > self.last_event:
                self.last_event = row["id"]
                detail = json.loads(row["detail"] or "{}")
                self.say(f"{row['kind']}: {row['message']}", detail.get("traceback", ""))

    def finish(self, summary, events: list) -> None:
        self.events(events)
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


def prompt_size_text(size: dict) -> str:
    """One request kind's mean prompt size: estimated text and images, and what the API reported."""
    text, images = size["text_tokens"] or 0, size["image_tokens"] or 0
    text = f"{size['calls']} call(s), about {text:,.0f} text + {images:,.0f} image tokens (estimated)"
    reported = size.get("reported_input_tokens") or 0
    return text + (f" ({reported:,.0f} input tokens reported)" if reported else " (the backend reports no tokens)")


def summary_lines(summary) -> list[str]:
    lines = [
        f"{summary.candidates} candidates, {summary.episodes} search/selection episodes, "
        f"{summary.saved_by_cascade} saved by the cascade, {busy_text(summary.utilisation)}"
    ]
    if summary.llm:
        lines.append("LLM: " + llm_text(summary.llm, summary.children))
        for kind, size in summary.llm.get("by_kind", {}).items():
            lines.append(f"  {kind} prompts: {prompt_size_text(size)}")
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
