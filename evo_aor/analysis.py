"""What the notebooks and the report show about a run, as pandas tables computed from `results.load`.

Everything comes from the run database alone (programs, evaluations, events, calls), so it works on
any run: finished or still running, `tune` or `llm`. Wall-clock times are mapped to the budget spent
by then: candidates proposed, search and selection episodes run, LLM calls made. Island bests are
read from the engine's `new_best` events and scored on their confirmed (search + selection)
evidence, as the engine admits them. The second half reads an ablation directory made by
`python -m evo_aor.ablate`: one run directory per arm and repeat.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from evo_aor.evolution.scoring import Score, SeedResult, descriptor
from evo_aor.evolution.stats import wilson_interval
from evo_aor.paths import CHECKOUT, existing_path
from evo_aor.results import Run, load
from evo_aor.rundir import DATABASE_FILE
from evo_aor.sandbox.layers import FLAG, LAYERS, weaker_text

NOT_CANDIDATES = ("founder", "migration", "reseed")  # programs the engine made itself, not proposals
CONFIRMED = ("search", "selection")
SPENT = ("candidates", "episodes", "llm_calls")
RESULTS_ROOT = CHECKOUT / "results"
ABLATION_MANIFEST = "ablation.toml"
ARM_RUN_DONE = "summary.json"  # written by the ablation when an arm-repeat's run has finished
ARM_RUN_DIR = re.compile(r"^(?P<arm>[a-z]+)-r(?P<repeat>\d+)$")


# == finding runs ==================================================================================


def latest_run(root: str | Path = RESULTS_ROOT) -> Path:
    """The most recently changed run directory under `root` (the notebooks' default)."""
    runs = [p.parent for p in Path(root).glob(f"*/{DATABASE_FILE}")]
    if not runs:
        raise FileNotFoundError(f"no run directories in {root}; set EVO_AOR_RUN to one")
    return max(runs, key=lambda p: (p / DATABASE_FILE).stat().st_mtime)


def latest_ablation(root: str | Path = RESULTS_ROOT) -> Path:
    """The most recently changed ablation directory under `root`."""
    found = [p.parent for p in Path(root).glob(f"ablation-*/{ABLATION_MANIFEST}")]
    if not found:
        raise FileNotFoundError(f"no ablation directories in {root}; set EVO_AOR_ABLATION to one")
    return max(found, key=lambda p: (p / ABLATION_MANIFEST).stat().st_mtime)


def example_runs(root: str | Path = RESULTS_ROOT / "examples") -> list[Path]:
    """Run directories kept under results/examples (e.g. the LLM inbox runs)."""
    return sorted(p.parent for p in Path(root).glob(f"**/{DATABASE_FILE}"))


# == budget spent over time =======================================================================


def candidate_times(run: Run) -> np.ndarray:
    """When each candidate (proposal) was recorded: children as programs, plus proposals that left no
    program (dropped, or rejected by validation; their event names the parent, not a child)."""
    programs, events = run.programs, run.events
    children = programs.loc[~programs["mutation_kind"].isin(NOT_CANDIDATES), "created"]
    rejected_children = set(programs.loc[programs["status"] == "rejected", "id"])
    no_program = events[
        (events["kind"] == "dropped")
        | ((events["kind"] == "rejection") & ~events["program_id"].isin(rejected_children))
    ]["time"]
    return np.sort(np.concatenate([children.to_numpy(float), no_program.to_numpy(float)]))


def spent_at(run: Run, times: Iterable[float]) -> pd.DataFrame:
    """Candidates, search/selection episodes and LLM calls recorded by each of `times`."""
    times = np.asarray(list(times), dtype=float)
    clocks = {
        "candidates": candidate_times(run),
        "episodes": np.sort(run.evaluations.loc[run.evaluations["split"] != "held_out", "created"].to_numpy(float)),
        "llm_calls": np.sort(run.calls["created"].to_numpy(float)),
    }
    return pd.DataFrame({name: np.searchsorted(clock, times, side="right") for name, clock in clocks.items()})


def run_end(run: Run) -> float:
    """The time of the last thing the run recorded."""
    stamps = [run.programs["created"], run.evaluations["created"], run.events["time"], run.calls["created"]]
    values = [float(s.max()) for s in stamps if len(s)]
    return max(values) if values else 0.0


def run_start(run: Run) -> float:
    """The time of the first thing the run recorded."""
    stamps = [run.programs["created"], run.events["time"]]
    values = [float(s.min()) for s in stamps if len(s)]
    return min(values) if values else 0.0


def _with_spent(run: Run, frame: pd.DataFrame) -> pd.DataFrame:
    frame = frame.reset_index(drop=True)
    return pd.concat([frame, spent_at(run, frame["time"])], axis=1)


# == scores =======================================================================================


def scores(run: Run, splits: Iterable[str] = CONFIRMED) -> dict[int, Score]:
    """Per program id (copies through their origin): its Score on the given splits."""
    splits = tuple(splits)
    evaluations = run.evaluations[run.evaluations["split"].isin(splits)]
    by_origin = {
        int(origin): Score.of(_seed_results(group)) for origin, group in evaluations.groupby("program_id", sort=False)
    }
    empty = Score(0, 0, 0.0, 0.0)
    pairs = zip(run.programs["id"], run.programs["score_id"], strict=True)
    return {int(p): by_origin.get(int(s), empty) for p, s in pairs}


def _seed_results(evaluations: pd.DataFrame) -> list[SeedResult]:
    return [SeedResult.of(row) for row in evaluations.itertuples()]


def score_change(run: Run, child: int, parent: int) -> float | None:
    """Child minus parent success rate on the search seeds both ran (None if they share none)."""
    search = run.evaluations[run.evaluations["split"] == "search"]
    origin = dict(zip(run.programs["id"], run.programs["score_id"], strict=True))
    results = {p: search[search["program_id"] == origin[p]].set_index("seed")["success"] for p in (child, parent)}
    common = results[child].index.intersection(results[parent].index)
    if len(common) == 0:
        return None
    return float(results[child][common].mean() - results[parent][common].mean())


def _score_columns(score: Score) -> dict:
    low, high = score.interval
    return {
        "successes": score.successes,
        "n": score.n,
        "rate": score.rate if score.n else np.nan,
        "low": low,
        "high": high,
    }


# == island bests =================================================================================


def island_bests(run: Run) -> pd.DataFrame:
    """Every change of an island's best (its `new_best` events, restarts included), with the new best's
    confirmed score, its Wilson interval and the budget spent by then."""
    confirmed = scores(run)
    events = run.events[run.events["kind"] == "new_best"]
    rows = [
        {"time": e.time, "island": int(e.island), "program_id": int(e.program_id)}
        | _score_columns(confirmed[int(e.program_id)])
        for e in events.itertuples()
    ]
    columns = ["time", "island", "program_id", "successes", "n", "rate", "low", "high"]
    return _with_spent(run, pd.DataFrame(rows, columns=columns))


def final_island_bests(run: Run) -> dict[int, int]:
    """Island -> its best at the end, as the engine recorded it."""
    last = run.islands.groupby("island").tail(1)
    return {int(r.island): int(r.best) for r in last.itertuples() if pd.notna(r.best)}


def best_program(run: Run) -> int | None:
    """The run's best program as the engine decided it: the island best with the highest Wilson lower
    bound on confirmed evidence (then progress, then fewer steps), after the run's last change."""
    recorded = run.islands["run_best"].dropna()
    return int(recorded.iloc[-1]) if len(recorded) else None


def run_best_history(run: Run) -> pd.DataFrame:
    """The run's best after every change of it, as the engine recorded it."""
    confirmed = scores(run)
    rows, current = [], None
    for row in run.islands.itertuples():
        if pd.notna(row.run_best) and int(row.run_best) != current:
            current = int(row.run_best)
            rows.append({"time": row.time, "program_id": current} | _score_columns(confirmed[current]))
    columns = ["time", "program_id", "successes", "n", "rate", "low", "high"]
    return _with_spent(run, pd.DataFrame(rows, columns=columns))


def held_out(run: Run, program_id: int) -> Score:
    """A program's score on the held-out seeds (n = 0 if it was not scored there)."""
    return scores(run, ["held_out"])[program_id]


def markers(run: Run, kinds: Iterable[str] = ("migration", "restart")) -> pd.DataFrame:
    """Events to mark on the curves (migrations and restarts by default), with the budget spent."""
    events = run.events[run.events["kind"].isin(tuple(kinds))][["time", "kind", "island", "program_id", "message"]]
    return _with_spent(run, events)


# == lineage ======================================================================================


def ancestors(run: Run, program_id: int) -> list[int]:
    """The program and every program it descends from (all parents, copies included), oldest first."""
    parents = dict(zip(run.programs["id"], run.programs["parent_ids"], strict=True))
    seen, stack = set(), [program_id]
    while stack:
        current = stack.pop()
        if current not in seen:
            seen.add(current)
            stack.extend(parents.get(current, []))
    return sorted(seen)


def founder_of(run: Run, program_id: int) -> int:
    """The seed program a program's first-parent line starts from."""
    parents = dict(zip(run.programs["id"], run.programs["parent_ids"], strict=True))
    while parents.get(program_id):
        program_id = parents[program_id][0]
    return program_id


def lineage(run: Run, program_id: int | None = None) -> pd.DataFrame:
    """The ancestry of a program (default: the run's best), oldest first: mutation kind, mutator,
    diagnosis, confidence, the mutator's note (e.g. the tune trial), the search score, the change
    against its first parent on shared seeds, and how many other children each ancestor had."""
    program_id = best_program(run) if program_id is None else program_id
    columns = [*PROGRAM_COLUMNS, "rate", "change", "other_children", "main_line"]
    if program_id is None:
        return pd.DataFrame(columns=columns)
    chain = ancestors(run, program_id)
    main_line = set()
    current = program_id
    while True:
        main_line.add(current)
        parents = run.programs.loc[run.programs["id"] == current, "parent_ids"].iloc[0]
        if not parents:
            break
        current = parents[0]
    search = scores(run, ["search"])
    first_parent = run.programs["parent_ids"].map(lambda p: p[0] if p else None)
    rows = []
    for row in run.programs[run.programs["id"].isin(chain)].itertuples():
        children = run.programs[first_parent == row.id]["id"]
        parent = row.parent_ids[0] if row.parent_ids else None
        rows.append(
            _program_row(row, search[row.id])
            | {
                "rate": search[row.id].rate if search[row.id].n else np.nan,
                "change": score_change(run, row.id, parent) if parent is not None else np.nan,
                "other_children": int((~children.isin(chain)).sum()),
                "main_line": row.id in main_line,
            }
        )
    return pd.DataFrame(rows, columns=columns)


# == diversity, failure modes, confidence ===========================================================


def descriptors(run: Run) -> dict[int, str]:
    """Per program: its behaviour descriptor, strategy family x dominant failure on the search seeds."""
    search = run.evaluations[run.evaluations["split"] == "search"]
    results = {int(p): _seed_results(g) for p, g in search.groupby("program_id")}
    return {
        int(row.id): descriptor(row.family, results[int(row.score_id)])
        if int(row.score_id) in results
        else f"{row.family}|unscored"
        for row in run.programs.itertuples()
    }


def _populations(run: Run) -> Iterator[tuple[float, int, frozenset[int]]]:
    """(time, island, the members it holds) after every change of an island's population, as the
    engine recorded it."""
    for row in run.islands.itertuples():
        yield row.time, int(row.island), frozenset(row.members)


def diversity(run: Run) -> pd.DataFrame:
    """After every change of an island's population: the strategy families and behaviour descriptors
    its members hold."""
    family = dict(zip(run.programs["id"], run.programs["family"], strict=True))
    descriptor = descriptors(run)
    rows = [
        {
            "time": time,
            "island": island,
            "members": len(held),
            "families": len({family[p] for p in held}),
            "descriptors": len({descriptor[p] for p in held}),
        }
        for time, island, held in _populations(run)
    ]
    return _with_spent(run, pd.DataFrame(rows, columns=["time", "island", "members", "families", "descriptors"]))


def family_spans(run: Run) -> pd.DataFrame:
    """Per island, each stretch in which a strategy family lived there (held by at least one member):
    when it arrived and left (a restart), in time and in candidates spent, and its most members at
    once. A family still held at the end has `held_at_end` set and leaves at the run's end."""
    family = dict(zip(run.programs["id"], run.programs["family"], strict=True))
    living: dict[tuple[int, str], dict] = {}
    rows = []
    for time, island, held in _populations(run):
        counts = Counter(family[p] for p in held)
        for key in [k for k in living if k[0] == island and k[1] not in counts]:
            rows.append(living.pop(key) | {"until": time, "held_at_end": False})
        for name, count in counts.items():
            span = living.setdefault((island, name), {"island": island, "family": name, "since": time, "members": 0})
            span["members"] = max(span["members"], count)
    end = run_end(run)
    rows += [span | {"until": end, "held_at_end": True} for span in living.values()]
    columns = ["island", "family", "since", "until", "members", "held_at_end"]
    frame = pd.DataFrame(rows, columns=columns).sort_values(["island", "since", "family"], ignore_index=True)
    frame["since_candidates"] = spent_at(run, frame["since"])["candidates"].to_numpy()
    frame["until_candidates"] = spent_at(run, frame["until"])["candidates"].to_numpy()
    return frame


def failure_modes(run: Run) -> pd.DataFrame:
    """Search episodes per generation (rows) by outcome (columns: success, then failure modes)."""
    search = run.evaluations[run.evaluations["split"] == "search"]
    generation = dict(zip(run.programs["id"], run.programs["generation"], strict=True))
    outcome = search["failure_mode"].where(~search["success"], "success").fillna("unknown")
    table = pd.crosstab(search["program_id"].map(generation).rename("generation"), outcome.rename("outcome"))
    return table[sorted(table.columns, key=lambda mode: (mode != "success", mode))]


def confidence_changes(run: Run) -> pd.DataFrame:
    """Children whose mutator stated a confidence, with the score change that followed."""
    stated = run.programs[run.programs["confidence"].notna() & run.programs["parent_ids"].map(bool)]
    rows = [
        {
            "program_id": row.id,
            "kind": row.mutation_kind,
            "status": row.status,
            "confidence": float(row.confidence),
            "change": score_change(run, row.id, row.parent_ids[0]),
        }
        for row in stated.itertuples()
    ]
    frame = pd.DataFrame(rows, columns=["program_id", "kind", "status", "confidence", "change"])
    return frame[frame["change"].notna()].reset_index(drop=True)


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
            ("best: held-out", _held_out_text(held_out(run, best))),
            ("its seed program", f"{founder} ({_kind_and_family(run, founder)})"),
            ("seed program: held-out", _held_out_text(held_out(run, founder))),
        ]
    return pd.DataFrame(rows, columns=["", "value"])


def summary(run: Run) -> pd.DataFrame:
    """The run at a glance: its settings, then what it spent and found."""
    return pd.concat([settings(run), results_summary(run)], ignore_index=True)


def _kind_and_family(run: Run, program_id: int) -> str:
    row = run.programs[run.programs["id"] == program_id].iloc[0]
    return f"{row['mutation_kind']}, family {row['family']}, island {row['island']}"


def _held_out_text(score: Score) -> str:
    return score.text() if score.n else "not scored"


def island_table(run: Run) -> pd.DataFrame:
    """Per island at the end: its best with confirmed and held-out scores, generations, restarts,
    families held and the number of children decided on it."""
    bests = final_island_bests(run)
    confirmed, held = scores(run), scores(run, ["held_out"])
    restarts = run.events[run.events["kind"] == "restart"]["island"].value_counts()
    rows = []
    for island, group in run.programs.groupby("island"):
        best = bests.get(int(island))
        rows.append(
            {
                "island": int(island),
                "best": best,
                "confirmed": confirmed[best].text() if best is not None else "-",
                "held-out": _held_out_text(held[best]) if best is not None else "-",
                "generations": int(group["generation"].max()),
                "restarts": int(restarts.get(island, 0)),
                "families": ", ".join(sorted(set(group["family"]))),
            }
        )
    return pd.DataFrame(rows)


PROGRAM_COLUMNS = ["id", "parents", "island", "generation", "kind", "mutator", "family", "status", "search"]
PROGRAM_COLUMNS += ["confidence", "diagnosis", "strategy", "note"]


def _program_row(row, search: Score) -> dict:
    """One program (a `run.programs` row) described: where it came from, its search score and the
    mutator's words about it (diagnosis, strategy, and its reasoning or the tune trial as `note`)."""
    return {
        "id": row.id,
        "parents": row.parent_ids,
        "island": row.island,
        "generation": row.generation,
        "kind": row.mutation_kind,
        "mutator": row.mutator,
        "family": row.family,
        "status": row.status,
        "search": f"{search.successes}/{search.n}" if search.n else "-",
        "confidence": row.confidence,
        "diagnosis": ", ".join(row.diagnosis),
        "strategy": row.strategy,
        "note": row.reason if isinstance(row.reason, str) else "",
    }


def programs_table(run: Run) -> pd.DataFrame:
    """Every program of the run, described as in `lineage`."""
    search = scores(run, ["search"])
    return pd.DataFrame(
        [_program_row(row, search[row.id]) for row in run.programs.itertuples()], columns=PROGRAM_COLUMNS
    )


# == ablations ====================================================================================


@dataclass(frozen=True)
class ArmRun:
    """One arm-repeat of an ablation: its run (None until it has a database) and whether it finished."""

    arm: str
    repeat: int
    path: Path
    run: Run | None
    finished: bool


@dataclass(frozen=True)
class Ablation:
    """An ablation directory: its manifest and its arm-repeat runs, per arm in repeat order."""

    path: Path
    manifest: dict
    arms: dict[str, list[ArmRun]]

    @property
    def target(self) -> float:
        return float(self.manifest.get("target", 0.8))


def load_ablation(path: str | Path) -> Ablation:
    path = existing_path(path)
    manifest_file = path / ABLATION_MANIFEST
    if not manifest_file.is_file():
        raise FileNotFoundError(f"{path} is not an evo-aor ablation (no {ABLATION_MANIFEST})")
    manifest = tomllib.loads(manifest_file.read_text())
    order = manifest.get("arms", [])
    arms: dict[str, list[ArmRun]] = {}
    for child in sorted(path.iterdir()):
        match = ARM_RUN_DIR.match(child.name)
        if match is None or not child.is_dir():
            continue
        run = load(child) if (child / DATABASE_FILE).is_file() else None
        arm_run = ArmRun(match["arm"], int(match["repeat"]), child, run, (child / ARM_RUN_DONE).is_file())
        arms.setdefault(match["arm"], []).append(arm_run)
    ranked = sorted(arms, key=lambda arm: (order.index(arm) if arm in order else len(order), arm))
    return Ablation(path, manifest, {arm: sorted(arms[arm], key=lambda r: r.repeat) for arm in ranked})


def candidates_to(run: Run, target: float) -> float:
    """Candidates spent when the run's best first reached `target` success (confirmed); inf if never."""
    history = run_best_history(run)
    reached = history[history["rate"] >= target - 1e-12]
    return float(reached["candidates"].iloc[0]) if len(reached) else math.inf


def calls_to_selection(run: Run, target: float = 0.95) -> float:
    """LLM calls made (repair rounds included) when the run's best first reached `target` on its
    selection seeds; inf if it never did."""
    selection = scores(run, ["selection"])
    for row in run_best_history(run).itertuples():
        score = selection[int(row.program_id)]
        if score.n and score.rate >= target - 1e-12:
            return float((run.calls["created"] <= row.time).sum())
    return math.inf


def founder_failure_gone(run: Run) -> bool | None:
    """Does the run's best no longer show, on the held-out seeds, the dominant failure its founder
    shows there? None when either was not scored there or the founder never failed."""
    best = best_program(run)
    if best is None:
        return None
    held = run.evaluations[run.evaluations["split"] == "held_out"]
    origin = dict(zip(run.programs["id"], run.programs["score_id"], strict=True))
    founder_failures = held[(held["program_id"] == origin[founder_of(run, best)]) & ~held["success"]]
    best_episodes = held[held["program_id"] == origin[best]]
    if founder_failures.empty or best_episodes.empty:
        return None
    dominant = founder_failures["failure_mode"].value_counts().idxmax()
    return not (best_episodes["failure_mode"] == dominant).any()


def tokens_per_call(run: Run) -> float:
    """Mean input tokens per LLM call: as the API reported them, else as estimated from the prompt."""
    calls = run.calls
    if calls.empty:
        return math.nan
    reported = calls["input_tokens"] + calls["cache_read_tokens"] + calls["cache_write_tokens"]
    if (reported > 0).all():
        return float(reported.mean())
    if "text_tokens_estimate" in calls and calls["text_tokens_estimate"].notna().all():
        return float((calls["text_tokens_estimate"] + calls["image_tokens_estimate"]).mean())
    return math.nan


def best_curve(run: Run, grid: Iterable[int]) -> pd.DataFrame:
    """The run's best confirmed success (and Wilson interval) after each number of candidates."""
    history = run_best_history(run)
    grid = np.asarray(list(grid))
    index = np.searchsorted(history["candidates"].to_numpy(), grid, side="right") - 1
    frame = pd.DataFrame({"candidates": grid})
    for column in ("rate", "low", "high"):
        values = np.append(history[column].to_numpy(float), np.nan)  # index -1: nothing scored yet
        frame[column] = values[index]
    return frame


def mean_interval(values: Iterable[float]) -> tuple[float, float, float]:
    """Mean and Student-t 95% interval of the mean (clipped to [0, 1]); NaN bounds for one value."""
    from scipy import stats

    values = np.asarray([v for v in values if not np.isnan(v)], dtype=float)
    if len(values) == 0:
        return np.nan, np.nan, np.nan
    mean = float(values.mean())
    if len(values) < 2:
        return mean, np.nan, np.nan
    half = float(stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values)))
    return mean, max(0.0, mean - half), min(1.0, mean + half)


def _finished_runs(ablation: Ablation, arm: str) -> list[Run]:
    return [r.run for r in ablation.arms[arm] if r.finished and r.run is not None]


def ablation_runs(ablation: Ablation) -> pd.DataFrame:
    """One row per finished arm-repeat: its seed, best program, held-out score, candidates to target."""
    rows = []
    for arm, arm_runs in ablation.arms.items():
        for arm_run in arm_runs:
            if not arm_run.finished or arm_run.run is None:
                continue
            run = arm_run.run
            best = best_program(run)
            score = held_out(run, best) if best is not None else Score(0, 0, 0.0, 0.0)
            rows.append(
                {
                    "arm": arm,
                    "repeat": arm_run.repeat,
                    "seed": run.config.get("seed"),
                    "best": best,
                    "held_out_successes": score.successes,
                    "held_out_n": score.n,
                    "held_out": score.rate if score.n else np.nan,
                    "candidates_to_target": candidates_to(run, ablation.target),
                    "llm_calls": len(run.calls),
                    "calls_to_selection_95": calls_to_selection(run),
                    "founder_failure_gone": founder_failure_gone(run),
                    "tokens_per_call": tokens_per_call(run),
                }
            )
    columns = ["arm", "repeat", "seed", "best", "held_out_successes", "held_out_n", "held_out"]
    columns += ["candidates_to_target", "llm_calls", "calls_to_selection_95", "founder_failure_gone", "tokens_per_call"]
    return pd.DataFrame(rows, columns=columns)


def ablation_table(ablation: Ablation) -> pd.DataFrame:
    """Per arm: finished runs, mean final held-out success of the best with a Student-t 95% interval
    over repeats, the pooled held-out episodes with their Wilson interval, and the median number of
    candidates to reach the target (inf: not reached by half the runs)."""
    per_run = ablation_runs(ablation)
    rows = []
    for arm in ablation.arms:
        runs = per_run[per_run["arm"] == arm]
        mean, low, high = mean_interval(runs["held_out"])
        successes, n = int(runs["held_out_successes"].sum()), int(runs["held_out_n"].sum())
        pooled_low, pooled_high = wilson_interval(successes, n) if n else (np.nan, np.nan)
        to_target = runs["candidates_to_target"].to_numpy(float)
        to_95 = runs["calls_to_selection_95"].to_numpy(float)
        gone = [g for g in runs["founder_failure_gone"] if g is not None and not pd.isna(g)]
        rows.append(
            {
                "arm": arm,
                "runs": len(runs),
                "held_out_mean": mean,
                "low": low,
                "high": high,
                "pooled": f"{successes}/{n}",
                "pooled_low": pooled_low,
                "pooled_high": pooled_high,
                "median_candidates_to_target": float(np.median(to_target)) if len(to_target) else np.nan,
                "reached": f"{int(np.isfinite(to_target).sum())}/{len(to_target)}",
                "llm_calls": int(runs["llm_calls"].sum()),
                "median_calls_to_selection_95": float(np.median(to_95)) if len(to_95) else np.nan,
                "reached_selection_95": f"{int(np.isfinite(to_95).sum())}/{len(to_95)}",
                "founder_failure_gone": f"{sum(gone)}/{len(gone)}",
                "tokens_per_call": float(runs["tokens_per_call"].mean()) if len(runs) else np.nan,
            }
        )
    return pd.DataFrame(rows)


def ablation_curves(ablation: Ablation) -> pd.DataFrame:
    """Per arm and number of candidates: the mean best confirmed success over repeats and its 95%
    interval (Student-t over repeats; the Wilson interval when there is one repeat)."""
    budget = int(ablation.manifest.get("search", {}).get("budget", 0))
    rows = []
    for arm in ablation.arms:
        curves = [best_curve(run, range(budget + 1)) for run in _finished_runs(ablation, arm)]
        for c in range(budget + 1):
            values = [curve["rate"].iloc[c] for curve in curves]
            mean, low, high = mean_interval(values)
            if len(curves) == 1:
                low, high = curves[0]["low"].iloc[c], curves[0]["high"].iloc[c]
            rows.append({"arm": arm, "candidates": c, "mean": mean, "low": low, "high": high, "runs": len(curves)})
    return pd.DataFrame(rows, columns=["arm", "candidates", "mean", "low", "high", "runs"])
