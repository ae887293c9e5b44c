"""The report's header and the notebooks' summary: what a run was set to do (task, mutator, model,
evidence preset, arm, budgets, sandbox) and what it spent and found; fields that do not apply say why.
"""

from __future__ import annotations

import json
import tomllib

import pandas as pd

from evo_aor.analysis.tables import (
    ABLATION_MANIFEST,
    ARM_RUN_DIR,
    NOT_CANDIDATES,
    best_program,
    candidate_times,
    founder_of,
    held_out,
    held_out_text,
    run_end,
    run_start,
    scores,
)
from evo_aor.runs.results import Run
from evo_aor.sandbox.layers import FLAG, LAYERS, weaker_text

# == spend and summary ============================================================================


def spend_over_time(run: Run) -> pd.DataFrame:
    """Cumulative episodes (per split), LLM tokens and cost against minutes since the run started."""
    start = run_start(run)
    rows = []
    for row in run.evaluations.itertuples():
        rows.append({"time": row.created, "split": row.split, "episodes": 1, "tokens": 0, "cost_usd": 0.0})
    for row in run.calls.itertuples():
        tokens = row.input_tokens + row.output_tokens + row.cache_read_tokens + row.cache_write_tokens
        rows.append({"time": row.created, "split": "", "episodes": 0, "tokens": tokens, "cost_usd": row.cost_usd})
    frame = pd.DataFrame(rows, columns=["time", "split", "episodes", "tokens", "cost_usd"]).sort_values("time")
    frame["minutes"] = (frame["time"] - start) / 60.0
    for split in ("search", "selection", "held_out"):
        frame[f"{split}_episodes"] = (frame["split"] == split).cumsum()
    frame["tokens"] = frame["tokens"].cumsum()
    frame["cost_usd"] = frame["cost_usd"].cumsum()
    return frame.drop(columns=["split", "episodes"]).reset_index(drop=True)


def stop_reason(run: Run) -> str:
    budget = run.events[run.events["kind"].isin(["budget", "stop"])]
    return str(budget["message"].iloc[-1]) if len(budget) else "not stopped (running, or killed)"


def settings(run: Run) -> pd.DataFrame:
    """What the run was set to do, for the top of a report: task, mutator, model, evidence preset, arm,
    budgets and seeds. Keys a run's config may lack are read defensively; a field that does not apply
    to the run says why."""
    config = run.config
    no_llm = no_llm_reason(config)
    seeds = [f"search {config.get('search_seeds', '-')} (cascade {config.get('cascade_seeds', '-')})"]
    seeds += [f"selection {config.get('selection_seeds', '-')}", f"held-out {config.get('held_out_seeds', '-')}"]
    rows = [
        ("task", str(config.get("task", "-"))),
        ("mutator", str(config.get("mutator", "-")) + (f" ({config.get('llm', '-')})" if no_llm is None else "")),
        ("model", model_text(run)),
        ("evidence", f"does not apply: {no_llm}" if no_llm else config.get("evidence") or NOT_RECORDED_EVIDENCE),
        ("arm", arm_text(run)),
        ("budget", f"{config.get('budget', '-')} candidates"),
        ("episode limit", _limit(config.get("max_episodes"), "{:,} search + selection episodes")),
        ("LLM call limit", f"does not apply: {no_llm}" if no_llm else _limit(config.get("max_llm_calls"), "{:,}")),
        ("cost limit", f"does not apply: {no_llm}" if no_llm else _limit(config.get("max_cost_usd"), "${:.2f}")),
        ("seeds", ", ".join(seeds) + f"; run seed {config.get('seed', '-')}"),
        ("horizon", str(config.get("horizon") or "the task's default")),
        ("sandbox", sandbox_text(run)),
    ]
    return pd.DataFrame(rows, columns=["", "value"])


def sandbox_text(run: Run) -> str:
    """Whether the run required every sandbox layer, and the layers it went without if it did not."""
    allowed = run.config.get("allow_weaker_sandbox")
    if not allowed:
        return f"every layer required ({', '.join(LAYERS)})"
    events = run.events[run.events["kind"] == "sandbox"] if "kind" in run.events else run.events.iloc[0:0]
    missing = {k: v for detail in events["detail"] for k, v in detail.items()} if len(events) else {}
    went = weaker_text(missing) if missing else "no layer was missing"
    return f"{FLAG} {allowed}: {went}"


NOT_RECORDED_EVIDENCE = "not recorded in the run's config"
RUN_MANIFESTS = ("manifest.toml", "manifest.json")  # optional notes kept with a run (e.g. who answered)
UNCOUNTED_TOKENS = {
    "inbox": "the inbox backend has no token counts (its replies are files)",
    "replay": "a replay spends no tokens (its replies were recorded in an earlier run)",
}


def no_llm_reason(config: dict) -> str | None:
    """Why a run makes no LLM calls (None for an llm run)."""
    mutator = config.get("mutator", "-")
    return None if mutator == "llm" else f"a {mutator} run makes no LLM calls"


def run_manifest(run: Run) -> dict:
    """The notes kept with a run (manifest.toml or manifest.json in its directory), or {}; an unreadable
    one reads as {}, so a report still renders."""
    for name in RUN_MANIFESTS:
        path = run.path / name
        if path.is_file():
            try:
                text = path.read_text()
                data = tomllib.loads(text) if name.endswith(".toml") else json.loads(text)
            except (OSError, UnicodeDecodeError, ValueError):
                return {}
            return data if isinstance(data, dict) else {}
    return {}


def model_text(run: Run) -> str:
    """Which model wrote the children: recorded in the manifest, or named by the backend's calls."""
    no_llm = no_llm_reason(run.config)
    if no_llm:
        return f"does not apply: {no_llm}"
    recorded = run_manifest(run).get("model")
    if recorded:
        return str(recorded)
    backend = str(run.config.get("llm", "-"))
    named = sorted({str(m) for m in run.calls["model"].dropna()} - {"inbox"}) if "model" in run.calls else []
    if backend == "inbox":
        return "not recorded: inbox replies are written outside the run"
    if backend.startswith("replay:"):
        return f"{', '.join(named) or 'not recorded'}, replayed from {backend.removeprefix('replay:')}"
    return ", ".join(named) or f"{run.config.get('model', '-')} (no call made yet)"


def arm_text(run: Run) -> str:
    """Single lineage or islands, with the ablation arm's name where the run records one (its config,
    its manifest, or the `<arm>-r<k>` folder of an ablation)."""
    config = run.config
    if config.get("single_lineage"):
        shape = "single lineage (one island, always mutating the current best)"
    else:
        islands = config.get("islands", "-")
        shape = f"{islands} island" + ("" if islands == 1 else "s")
    arm = config.get("arm") or run_manifest(run).get("arm")
    folder = ARM_RUN_DIR.match(run.path.name)
    if not arm and folder and (run.path.parent / ABLATION_MANIFEST).is_file():
        arm = folder["arm"]
    return f"{arm}: {shape}" if arm else shape


def _limit(value, form: str) -> str:
    return "none" if value is None else form.format(value)


def token_reason(run: Run) -> str | None:
    """Why the run's token and cost figures are not counts (None where they are)."""
    no_llm = no_llm_reason(run.config)
    if no_llm:
        return no_llm
    if run.calls.empty:
        return "no LLM call was made"
    backends = set(run.calls["backend"])
    if backends <= set(UNCOUNTED_TOKENS):
        return "; ".join(UNCOUNTED_TOKENS[b] for b in sorted(backends))
    return None


def _llm_rows(run: Run) -> list[tuple[str, str]]:
    calls, reason = run.calls, token_reason(run)
    if no_llm_reason(run.config):
        return [("LLM calls, tokens, cost", f"none: {reason}")]
    per_backend = calls["backend"].value_counts()
    backends = ", ".join(f"{n} {b}" if len(per_backend) > 1 else b for b, n in per_backend.items())
    rows = [("LLM calls", f"{len(calls)} ({backends})" if len(calls) else "0")]
    if reason:
        return [
            *rows,
            ("tokens and cost", f"{'unknown' if len(calls) else 'none'}: {reason}"),
            *_prompt_size_rows(calls),
        ]
    counted = calls[~calls["backend"].isin(list(UNCOUNTED_TOKENS))]
    tokens = {c: int(counted[f"{c}_tokens"].sum()) for c in ("input", "output", "cache_read", "cache_write")}
    cost = float(counted["cost_usd"].sum())
    unpriced = cost == 0 and sum(tokens.values()) > 0
    rows += [
        ("tokens in / out", f"{tokens['input']:,} / {tokens['output']:,}"),
        ("cache read / write", f"{tokens['cache_read']:,} / {tokens['cache_write']:,}"),
        ("cost", "unknown: no price recorded for the model" if unpriced else f"${cost:.2f}"),
    ]
    if len(counted) < len(calls):
        rows.append(("calls without token counts", str(len(calls) - len(counted))))
    return rows + _prompt_size_rows(calls)


def _prompt_size_rows(calls: pd.DataFrame) -> list[tuple[str, str]]:
    """Per request kind, the mean prompt size as estimated from its text and images (the estimate
    exists for inbox runs too, which report no tokens)."""
    if calls.empty or "text_tokens_estimate" not in calls or calls["text_tokens_estimate"].isna().all():
        return []
    rows = []
    for kind, group in calls.groupby("kind"):
        text, images = group["text_tokens_estimate"].mean(), group["image_tokens_estimate"].mean()
        rows.append(
            (
                f"{kind} prompt size",
                f"about {text + images:,.0f} tokens ({text:,.0f} text, {images:,.0f} images; estimated)",
            )
        )
    return rows


def results_summary(run: Run) -> pd.DataFrame:
    """What the run spent and found: stop reason, candidates, episodes, time, events, LLM spend, best."""
    programs, evaluations = run.programs, run.evaluations
    kinds = run.events["kind"].value_counts()
    per_split = evaluations["split"].value_counts()
    children = programs[~programs["mutation_kind"].isin(NOT_CANDIDATES)]
    best = best_program(run)
    rows = [
        ("run", str(run.path)),
        ("stopped", stop_reason(run)),
        ("candidates", str(len(candidate_times(run)))),
        ("children by status", ", ".join(f"{k} {v}" for k, v in children["status"].value_counts().items()) or "-"),
        ("episodes", ", ".join(f"{s} {per_split.get(s, 0)}" for s in ("search", "selection", "held_out"))),
        ("episode time", f"{evaluations['wall_s'].sum() / 60:.1f} worker-minutes"),
        ("wall time", f"{(run_end(run) - run_start(run)) / 60:.1f} minutes"),
        ("cascade stops", str(kinds.get("cascade_stop", 0))),
        ("migrations, restarts", f"{kinds.get('migration', 0)}, {kinds.get('restart', 0)}"),
        *_llm_rows(run),
    ]
    if best is not None:
        founder = founder_of(run, best)
        rows += [
            ("best program", f"{best} ({_kind_and_family(run, best)})"),
            ("best: search", scores(run, ["search"])[best].text()),
            ("best: confirmed", scores(run)[best].text()),
            ("best: held-out", held_out_text(held_out(run, best))),
            ("its seed program", f"{founder} ({_kind_and_family(run, founder)})"),
            ("seed program: held-out", held_out_text(held_out(run, founder))),
        ]
    return pd.DataFrame(rows, columns=["", "value"])


def summary(run: Run) -> pd.DataFrame:
    """The run at a glance: its settings, then what it spent and found."""
    return pd.concat([settings(run), results_summary(run)], ignore_index=True)


def _kind_and_family(run: Run, program_id: int) -> str:
    row = run.programs[run.programs["id"] == program_id].iloc[0]
    return f"{row['mutation_kind']}, family {row['family']}, island {row['island']}"
