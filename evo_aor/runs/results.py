"""Reading a run for notebooks and reports: `load(run_dir)` returns pandas DataFrames."""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from evo_aor.config import SearchConfig, make_config, merged_sections
from evo_aor.paths import existing_path
from evo_aor.runs.rundir import DATABASE_FILE
from evo_aor.runs.store import read_only, recorded_outcome, tables_of

if TYPE_CHECKING:
    from evo_aor.sim.episode_config import EpisodeConfig

ISLAND_COLUMNS = ["id", "time", "island", "generation", "members", "best", "archive", "run_best"]


@dataclass(frozen=True)
class Run:
    """A run's tables: programs, evaluations, events, calls (one row per LLM call) and islands (a row
    per change of an island's members, best or archive, with the run's best after it)."""

    path: Path
    programs: pd.DataFrame
    evaluations: pd.DataFrame
    events: pd.DataFrame
    calls: pd.DataFrame
    config: dict
    islands: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=ISLAND_COLUMNS))


def load(run_dir: str | Path) -> Run:
    """Load a run directory (read-only; safe while the search is still writing)."""
    path = existing_path(run_dir)
    database = path / DATABASE_FILE
    if not database.is_file():
        raise FileNotFoundError(f"{path} is not an evo-aor run (no {DATABASE_FILE})")
    with read_only(database) as connection:
        programs = pd.read_sql_query("SELECT * FROM programs ORDER BY id", connection)
        evaluations = pd.read_sql_query(
            "SELECT id, program_id, split, seed, success, steps, best_staged_reward, failure_mode, failure, wall_s,"
            " created FROM evaluations ORDER BY id",
            connection,
        )
        events = pd.read_sql_query("SELECT * FROM events ORDER BY id", connection)
        calls = pd.read_sql_query("SELECT * FROM calls ORDER BY id", connection)
        islands = (
            pd.read_sql_query("SELECT * FROM island_history ORDER BY id", connection)
            if "island_history" in tables_of(connection)
            else pd.DataFrame(columns=ISLAND_COLUMNS)  # a run made before island history was recorded
        )
    programs["parent_ids"] = programs["parent_ids"].map(json.loads)
    programs["diagnosis"] = programs["diagnosis"].map(lambda d: json.loads(d) if isinstance(d, str) else [])
    programs["score_id"] = programs["origin_id"].fillna(programs["id"]).astype(int)
    evaluations["success"] = evaluations["success"].astype(bool)
    events["detail"] = events["detail"].map(lambda d: json.loads(d) if isinstance(d, str) else {})
    islands["members"] = islands["members"].map(json.loads)
    islands["archive"] = islands["archive"].map(json.loads)
    config = (
        merged_sections(tomllib.loads((path / "config.toml").read_text())) if (path / "config.toml").is_file() else {}
    )
    return Run(path, programs, evaluations, events, calls, config, islands)


def outcome(run_dir: str | Path, program_id: int, split: str, seed: int) -> dict | None:
    """The full EpisodeOutcome JSON of one recorded episode."""
    return recorded_outcome(Path(run_dir) / DATABASE_FILE, program_id, split, seed)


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
    from evo_aor.sim.episode_config import episode_config_for  # the simulator stack, only when an episode will run

    known = {f.name for f in fields(SearchConfig)}
    config = make_config(**{k: v for k, v in run.config.items() if k in known})
    return episode_config_for(config if horizon is None else replace(config, horizon=horizon))
