"""What the notebooks and the report show about a run, as pandas tables computed from
`runs.results.load`.

Everything comes from the run database alone (programs, evaluations, events, calls, island history),
so it works on any run: finished or still running, `tune` or `llm`. Wall-clock times are mapped to
the budget spent by then: candidates proposed, search and selection episodes run, LLM calls made.
Island populations and bests are read as the engine recorded them (the island history and its
`new_best` events) and scored on their confirmed (search + selection) evidence.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from evo_aor.evolution.scoring import Score, SeedResult, descriptor
from evo_aor.paths import CHECKOUT
from evo_aor.runs.results import Run
from evo_aor.runs.rundir import DATABASE_FILE
from evo_aor.vocab import COPY_KINDS, Kind

NOT_CANDIDATES = (Kind.FOUNDER, *sorted(COPY_KINDS))  # programs the engine made itself, not proposals
CONFIRMED = ("search", "selection")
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
                "held-out": held_out_text(held[best]) if best is not None else "-",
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


def held_out_text(score: Score) -> str:
    return score.text() if score.n else "not scored"
