"""`llm`: the multimodal reflect-and-rewrite mutator (the AOR step), for any LLM backend.

The engine re-runs a few of the parent's failed seeds with key frames first (`evidence_seeds`);
a proposal builds a prompt from the template of its kind (reflect, crossover, explore) with the
evidence (score, per-seed table, failure histogram, those failure episodes as contact sheets,
lineage memory, tabu list, initial-state hint, regression note), and asks for a `submit_program`
answer. Edits that do not apply, or code the sandbox rejects, get a `repair` round with the exact
error, at most R rounds; then the proposal is dropped and the parent stays. Before each call the
proposal checks its budget: the calls it may make and the call's worst-case cost. Every round is
returned as a call record.
"""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path

from evo_aor.config import SearchConfig
from evo_aor.evolution.scoring import Score
from evo_aor.mutators.base import LineageEntry, MutationContext, ProgramView, Proposal, ProposalBudget
from evo_aor.mutators.llm import evidence
from evo_aor.mutators.llm.edits import EditError, apply_edits
from evo_aor.mutators.llm.evidence import EvidencePreset
from evo_aor.mutators.llm.prompting import Prompts, RunFacts
from evo_aor.mutators.llm.schema import SubmissionError, parse_submission
from evo_aor.mutators.llm.systematic import initial_state_hint
from evo_aor.mutators.llm.types import ImagePart, LLMBackend, LLMReply, LLMRequest, TextPart
from evo_aor.program import Program
from evo_aor.runs.rundir import DATABASE_FILE, RunDirectory
from evo_aor.runs.store import recorded_replies as read_recorded_replies
from evo_aor.sandbox.validate import ValidationError
from evo_aor.sim.episode_config import episode_config_for
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import get_task
from evo_aor.sim.tasks.facts import measure
from evo_aor.vocab import Kind

MAX_IMAGES = 8


class LLMMutator:
    name = "llm"
    kinds = (Kind.REFLECT, Kind.CROSSOVER, Kind.EXPLORE)

    def __init__(
        self,
        backend: LLMBackend,
        prompts: Prompts,
        task: str,
        run: RunFacts,
        preset: EvidencePreset = evidence.PRESETS["full"],
        repair_rounds: int = 2,
        failure_episodes: int = 3,
        backoff_s: float = 2.0,
        max_backoff_s: float = 120.0,
    ):
        self.backend = backend
        self.prompts = prompts
        self.task = get_task(task)
        self.run = run
        self.preset = preset
        self.repair_rounds = repair_rounds
        self.failure_episodes = failure_episodes
        # Files and recordings are answered in order, and an agent answering the inbox (or a replay
        # of one) should see each child's score before the next request, as in the AOR loop.
        self.concurrent = self.overlap = backend.concurrent
        self.calls_per_proposal = 1 + repair_rounds
        self.backoff_s, self.max_backoff_s = backoff_s, max_backoff_s
        self._failures = 0  # proposals in a row whose LLM calls failed outright
        self._lock = threading.Lock()
        self._system = (TextPart(prompts.system(self.task, run), cache=True),)

    # -- the proposal ----------------------------------------------------------------------

    def evidence_seeds(self, context: MutationContext) -> list[int]:
        return evidence.failure_seeds(context.parent.outcomes, self.failure_episodes, self.preset)

    def propose(self, context: MutationContext) -> Proposal:
        self._back_off()
        request = self._request(context)
        calls: list[dict] = []
        spent_usd = 0.0
        previous: dict | None = None
        error = ""
        for round_index in range(self.repair_rounds + 1):
            if round_index:
                request = self._repair_request(context, error, previous, round_index)
            over = _over_budget(context.budget, len(calls), spent_usd, self.backend.worst_case_cost_usd(request))
            if over is not None:
                return self._drop(context, calls, over[1], over_budget=over[0])
            reply = self.backend.complete(request)
            calls.append(_call_record(request, reply, round_index, self.backend.name))
            spent_usd += reply.cost_usd
            if reply.tool_input is None:  # the service failed after its retries: nothing to repair
                with self._lock:
                    self._failures += 1
                return self._drop(context, calls, f"LLM call failed: {reply.error}", failure=_failure_class(reply))
            with self._lock:
                self._failures = 0
            previous = reply.tool_input
            try:
                submission = parse_submission(reply.tool_input)
                source = (
                    submission.code
                    if submission.code is not None
                    else apply_edits(context.parent.source, submission.edits)
                )
                Program(source)
            except (SubmissionError, EditError, ValidationError) as fault:
                error = f"{type(fault).__name__}: {fault}"
                calls[-1]["error"] = error  # the reply arrived but could not be used
                continue
            calls[-1]["confidence"] = submission.confidence
            family = _family(submission.strategy) if context.kind == "explore" else None
            return Proposal(
                source=source,
                kind=context.kind,
                mutator=self.name,
                strategy=submission.strategy,
                family=family,
                diagnosis=submission.diagnosis,
                confidence=submission.confidence,
                reason=" ".join(submission.reasoning.split())[:500],
                calls=tuple(calls),
            )
        reason = f"no usable answer after {self.repair_rounds} repair round(s): {error}"
        return self._drop(context, calls, reason, failure="no usable answer after the repair rounds")

    def feedback(self, proposal: Proposal, child: Score | None, parent: Score) -> None:
        """Nothing to learn online; the confidence and score change are in the database."""

    def _back_off(self) -> None:
        """After calls that failed outright (an outage, endless bad replies), wait 1x, 2x, 4x... the base."""
        with self._lock:
            failures = self._failures
        if failures:
            time.sleep(min(self.max_backoff_s, self.backoff_s * 2 ** (failures - 1)))

    def _drop(
        self,
        context: MutationContext,
        calls: list[dict],
        reason: str,
        failure: str | None = None,
        over_budget: str | None = None,
    ) -> Proposal:
        return Proposal(
            None,
            context.kind,
            self.name,
            reason=reason,
            failure=failure,
            over_budget=over_budget,
            calls=tuple(calls),
        )

    # -- prompts -------------------------------------------------------------------------------

    def _request(self, context: MutationContext) -> LLMRequest:
        parent = context.parent
        episodes, images = self._failure_evidence(context, parent)
        values = {
            "island": context.island,
            "generation": context.generation,
            "parent_id": parent.id,
            "parent_strategy": parent.strategy,
            "parent_score": parent.score.text(),
            "failure_histogram": evidence.failure_histogram(parent.outcomes, self.preset),
            "seed_table": evidence.seed_table(parent.outcomes, self.preset),
            "failure_episodes": episodes,
            "sheet_note": evidence.sheet_note(self.preset) if images else "",
            "tabu": _tabu_text(context),
            "parent_source": parent.source.rstrip(),
        }
        if context.kind == "reflect":
            values |= {
                "initial_state_hint": initial_state_hint(parent.outcomes) + "\n" if self.preset.hint else "",
                "regression_note": _regression(context),
                "lineage": _lineage_text(context),
                "stagnation_note": f"\nThis island has not improved for {context.stagnation} generations: consider "
                "a different approach rather than another small tweak.\n"
                if context.stagnation >= 2
                else "",
            }
        elif context.kind == "crossover":
            partner = context.partner
            values |= {
                "partner_id": partner.id,
                "partner_strategy": partner.strategy,
                "partner_island": partner.island,
                "partner_score": partner.score.text(),
                "partner_failure_histogram": evidence.failure_histogram(partner.outcomes, self.preset),
                "partner_seed_table": evidence.seed_table(partner.outcomes, self.preset),
                "partner_source": partner.source.rstrip(),
            }
        else:
            values["stagnation"] = context.stagnation
        text = self.prompts.render(context.kind, **values)
        content = (TextPart(text), *images)
        return LLMRequest(
            context.kind,
            self._system,
            content,
            metadata={"island": context.island, "parent_id": parent.id, "parent_source": parent.source},
        )

    def _failure_evidence(self, context: MutationContext, parent: ProgramView) -> tuple[str, list[ImagePart]]:
        if not context.evidence:
            if any(not o.success for o in parent.outcomes):
                shown = self.evidence_seeds(context)
                summaries = [self._summary(o) for o in parent.outcomes if o.seed in shown]
                return "\n\n".join(summaries), []
            return "No failures on the search seeds.", []
        sheets_dir = (context.run_dir or Path(".")) / "sheets" / f"{parent.id:05d}"
        sections, images = [], []
        for outcome in context.evidence:
            sections.append(self._summary(outcome))
            sheet = evidence.contact_sheet(outcome, sheets_dir / f"seed{outcome.seed}.png", self.preset)
            if sheet is not None and len(images) < MAX_IMAGES:
                how = outcome.failure_mode if self.preset.failure_modes else "failed"
                images.append(ImagePart(str(sheet), caption=f"seed {outcome.seed}: {how}"))
        return "\n\n".join(sections), images

    def _summary(self, outcome: EpisodeOutcome) -> str:
        return evidence.episode_summary(outcome, self.preset, self.run.step_budget_ms)

    def _repair_request(self, context: MutationContext, error: str, previous: dict | None, round_index: int):
        what = (
            "Each SEARCH block must be copied exactly from the parent program below and occur in it once."
            if "EditError" in error
            else "The program must pass the sandbox rules in the system prompt and keep the required interface."
            if "ValidationError" in error
            else "The answer must have the fields of the submit_program tool: diagnosis, reasoning, strategy, "
            "confidence, and exactly one of edits or code."
        )
        text = self.prompts.render(
            "repair",
            round=round_index,
            rounds=self.repair_rounds,
            error=error,
            what_to_do=what,
            parent_source=context.parent.source.rstrip(),
            how_to_answer=self.run.how_to_answer,
            previous_answer=json.dumps(previous, indent=1)[:20_000] if previous is not None else "(none)",
        )
        return LLMRequest(
            "repair",
            self._system,
            (TextPart(text),),
            metadata={"island": context.island, "parent_id": context.parent.id, "parent_source": context.parent.source},
        )


def make_llm_mutator(run: RunDirectory) -> LLMMutator:
    """The llm mutator of a run, with the backend its config names."""
    config = run.config
    spec = config.llm
    if spec == "anthropic":
        from evo_aor.mutators.llm.backends.anthropic import AnthropicBackend

        backend: LLMBackend = AnthropicBackend(
            model=config.model, max_concurrency=config.proposals_in_flight, max_image_side=1024
        )
    elif spec == "inbox":
        from evo_aor.mutators.llm.backends.inbox import InboxBackend

        backend = InboxBackend(run.path / "inbox")
    else:
        from evo_aor.mutators.llm.backends.replay import ReplayBackend

        replies = recorded_replies(Path(spec.split(":", 1)[1]))
        backend = ReplayBackend(replies[run.db.count("calls") :])  # a resumed replay continues where it was
    return LLMMutator(
        backend,
        Prompts(config.prompts_dir),
        config.task,
        run_facts_for(config, backend.answer_instructions),
        evidence.PRESETS[config.evidence],
        config.repair_rounds,
        config.failure_episodes,
        config.llm_backoff_s,
    )


def recorded_replies(run_dir: Path) -> list[dict]:
    """The replies recorded in an earlier run, in call order, for the replay backend."""
    database = run_dir / DATABASE_FILE
    if not database.is_file():
        raise FileNotFoundError(f"replay source {run_dir} is not an evo-aor run (no {DATABASE_FILE})")
    return read_recorded_replies(database)


def _call_record(request: LLMRequest, reply: LLMReply, round_index: int, backend: str) -> dict:
    text, images = request.render()
    size = request.size()
    return {
        "text_tokens_estimate": size.text_tokens,
        "image_tokens_estimate": size.image_tokens,
        "kind": request.kind,
        "round": round_index,
        "backend": backend,
        "model": reply.model,
        "prompt": {"text": text, "images": images},
        "reply": reply.to_dict(),
        "input_tokens": reply.input_tokens,
        "output_tokens": reply.output_tokens,
        "cache_read_tokens": reply.cache_read_tokens,
        "cache_write_tokens": reply.cache_write_tokens,
        "cost_usd": reply.cost_usd,
        "latency_s": reply.latency_s,
        "error": reply.error,
    }


def _over_budget(budget: ProposalBudget, calls: int, spent_usd: float, worst_case_usd: float) -> tuple[str, str] | None:
    """(which limit, why) if the next call would break the proposal's budget; None if it fits."""
    if budget.llm_calls is not None and calls >= budget.llm_calls:
        return "llm_calls", f"the run's LLM-call budget is spent ({calls} call(s) made, {budget.llm_calls} allowed)"
    if budget.cost_usd is not None and spent_usd + worst_case_usd > budget.cost_usd:
        left = max(budget.cost_usd - spent_usd, 0.0)
        why = f"the next call may cost up to ${worst_case_usd:.4f}, ${left:.4f} is left for this proposal"
        return "cost_usd", why
    return None


def _failure_class(reply: LLMReply) -> str:
    """A failed call's category: the error class the backend named, without the details."""
    head = (reply.error or "unknown error").split(":", 1)[0].strip()
    return f"LLM call failed: {head[:80]}"


def _tabu_text(context: MutationContext) -> str:
    if not context.tabu:
        return "(none yet)"
    return "\n".join(
        f'- island {t.island}, {t.family}: "{t.strategy}", best confirmed {t.score.text()}, '
        + ("still on the island" if t.alive else "gone (removed by a restart or reset)")
        for t in context.tabu
    )


def _lineage_text(context: MutationContext) -> str:
    if not context.lineage:
        return "(no earlier attempts on this lineage)"
    lines = []
    for entry in context.lineage:
        change = "not evaluated" if entry.score_change is None else _change_text(entry)
        confidence = "?" if entry.confidence is None else f"{entry.confidence:.2f}"
        diagnosis = ", ".join(entry.diagnosis) or "-"
        fate = "kept (an ancestor of this program)" if entry.kept else entry.status
        lines.append(
            f"- program {entry.program_id} from {entry.parent_id} ({entry.kind}): diagnosis [{diagnosis}], "
            f'strategy "{entry.strategy}", confidence {confidence}, {change}, {fate}'
        )
    return "\n".join(lines)


def _change_text(entry: LineageEntry) -> str:
    if entry.seeds_compared == entry.search_seeds:
        return f"success {entry.score_change:+.0%} vs its parent on the same {entry.seeds_compared} search seeds"
    return (
        f"success {entry.score_change:+.0%} vs its parent on the {entry.seeds_compared} of "
        f"{entry.search_seeds} search seeds it ran before the cascade stopped it"
    )


def _regression(context: MutationContext) -> str:
    if context.previous is None:
        return ""
    note = evidence.regression_note(context.parent.outcomes, context.previous.outcomes)
    return note + "\n" if note else ""


def _family(strategy: str) -> str:
    words = re.findall(r"[a-z0-9]+", strategy.lower())
    return "explore-" + "-".join(words[:4]) if words else "explore"


def run_facts_for(config: SearchConfig, how_to_answer: str) -> RunFacts:
    """What the system prompt says of a run with `config`: its episode settings and the task's measured facts."""
    task = get_task(config.task)
    episodes = episode_config_for(config)
    return RunFacts(
        horizon=episodes.horizon_for(task),
        success_hold_steps=episodes.success_hold_steps,
        step_budget_ms=config.step_budget_ms,
        step_hard_limit_s=config.step_hard_limit_s,
        robot_facts=measure(task).text(),
        how_to_answer=how_to_answer,
    )
