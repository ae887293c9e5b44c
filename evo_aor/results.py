"""Reading a run for notebooks and reports: `load(run_dir)` returns pandas DataFrames."""

from __future__ import annotations

import json
import sqlite3
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from evo_aor.config import SearchConfig, make_config
from evo_aor.paths import existing_path
from evo_aor.rundir import DATABASE_FILE

if TYPE_CHECKING:
    from evo_aor.episode import EpisodeConfig


@dataclass(frozen=True)
class Run:
    """A run's tables: programs, evaluations, events and calls (one row per LLM call)."""

    path: Path
    programs: pd.DataFrame
    evaluations: pd.DataFrame
    events: pd.DataFrame
    calls: pd.DataFrame
    config: dict


def load(run_dir: str | Path) -> Run:
    """Load a run directory (read-only; safe while the search is still writing)."""
    path = existing_path(run_dir)
    database = path / DATABASE_FILE
    if not database.is_file():
        raise FileNotFoundError(f"{path} is not an evo-aor run (no {DATABASE_FILE})")
    connection = sqlite3.connect(f"file:{database}?mode=ro", uri=True)
    try:
        programs = pd.read_sql_query("SELECT * FROM programs ORDER BY id", connection)
        evaluations = pd.read_sql_query(
            "SELECT id, program_id, split, seed, success, steps, best_staged_reward, failure_mode, failure, wall_s,"
            " created FROM evaluations ORDER BY id",
            connection,
        )
        events = pd.read_sql_query("SELECT * FROM events ORDER BY id", connection)
        calls = pd.read_sql_query("SELECT * FROM calls ORDER BY id", connection)
    finally:
        connection.close()
    programs["parent_ids"] = programs["parent_ids"].map(json.loads)
    programs["diagnosis"] = programs["diagnosis"].map(lambda d: json.loads(d) if isinstance(d, str) else [])
    programs["score_id"] = programs["origin_id"].fillna(programs["id"]).astype(int)
    evaluations["success"] = evaluations["success"].astype(bool)
    events["detail"] = events["detail"].map(lambda d: json.loads(d) if isinstance(d, str) else {})
    config = tomllib.loads((path / "config.toml").read_text()) if (path / "config.toml").is_file() else {}
    return Run(path, programs, evaluations, events, calls, config)


def outcome(run_dir: str | Path, program_id: int, split: str, seed: int) -> dict | None:
    """The full EpisodeOutcome JSON of one recorded episode."""
    connection = sqlite3.connect(f"file:{Path(run_dir) / DATABASE_FILE}?mode=ro", uri=True)
    try:
        row = connection.execute(
            "SELECT outcome FROM evaluations WHERE program_id = ? AND split = ? AND seed = ?", (program_id, split, seed)
        ).fetchone()
    finally:
        connection.close()
    return None if row is None else json.loads(row[0])


def program_scores(run: Run, split: str = "search") -> pd.DataFrame:
    """Per program: successes, episodes and success rate on one split (copies share their origin's)."""
    evaluations = run.evaluations[run.evaluations["split"] == split]
    grouped = (
        evaluations.groupby("program_id")["success"]
        .agg(["sum", "count"])
        .rename(columns={"sum": "successes", "count": "n"})
    )
    scores = run.programs[["id", "score_id", "island", "generation", "family", "mutation_kind", "status"]].merge(
        grouped, left_on="score_id", right_index=True, how="left"
    )
    scores[["successes", "n"]] = scores[["successes", "n"]].fillna(0).astype(int)
    scores["rate"] = scores["successes"] / scores["n"].where(scores["n"] > 0)
    return scores


def episode_config(run: Run, horizon: int | None = None) -> EpisodeConfig:
    """The EpisodeConfig of the run's episodes (horizon and time limits, no per-step trace), to run one
    of its programs again for a report or a video; `horizon` overrides the run's."""
    from evo_aor.episode import episode_config_for  # the simulator stack, only when an episode will run

    known = {f.name for f in fields(SearchConfig)}
    config = make_config(**{k: v for k, v in run.config.items() if k in known})
    return episode_config_for(config if horizon is None else replace(config, horizon=horizon))
