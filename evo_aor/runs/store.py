"""The run database: one SQLite file (WAL) per run, written as each result arrives.

Tables: programs, evaluations (one row per program, split and seed, unique), calls (LLM calls),
events (migration, restart, rejection, budget, new best...), state (the engine's snapshot, written in
the same transaction as the result that changed it). A `kill -9` therefore loses only the work that
was in flight, and a resume rebuilds the engine from this file alone.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS programs (
    id INTEGER PRIMARY KEY,
    parent_ids TEXT NOT NULL,          -- JSON list
    origin_id INTEGER,                 -- for copies (migrants, reseeds): the program whose episodes they share
    island INTEGER NOT NULL,
    generation INTEGER NOT NULL,
    code_hash TEXT NOT NULL,
    strategy TEXT NOT NULL,
    family TEXT NOT NULL,
    mutation_kind TEXT NOT NULL,       -- founder, tune, reflect, crossover, explore, migration, reseed
    mutator TEXT NOT NULL,
    status TEXT NOT NULL,              -- queued, evaluating, evaluated, stopped, duplicate, rejected, dropped
    reason TEXT,
    path TEXT,
    migrant INTEGER NOT NULL DEFAULT 0,
    diagnosis TEXT,                    -- JSON list (LLM mutations)
    confidence REAL,
    created REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS programs_hash ON programs(code_hash);
CREATE TABLE IF NOT EXISTS evaluations (
    id INTEGER PRIMARY KEY,
    program_id INTEGER NOT NULL REFERENCES programs(id),
    split TEXT NOT NULL,               -- search, selection, held_out
    seed INTEGER NOT NULL,
    success INTEGER NOT NULL,
    steps INTEGER NOT NULL,
    best_staged_reward REAL NOT NULL,
    failure_mode TEXT,
    failure TEXT,
    wall_s REAL NOT NULL,
    outcome TEXT NOT NULL,             -- EpisodeOutcome JSON, without the per-step trace
    created REAL NOT NULL,
    UNIQUE (program_id, split, seed)
);
CREATE TABLE IF NOT EXISTS calls (
    id INTEGER PRIMARY KEY,
    program_id INTEGER,                -- the child it produced, if any
    island INTEGER,
    parent_id INTEGER,
    kind TEXT NOT NULL,                -- reflect, crossover, explore, repair
    round INTEGER NOT NULL,
    backend TEXT NOT NULL,
    model TEXT,
    prompt TEXT NOT NULL,              -- JSON: text and image file references
    reply TEXT,                        -- JSON: tool input or error
    input_tokens INTEGER NOT NULL DEFAULT 0,
    output_tokens INTEGER NOT NULL DEFAULT 0,
    cache_read_tokens INTEGER NOT NULL DEFAULT 0,
    cache_write_tokens INTEGER NOT NULL DEFAULT 0,
    cost_usd REAL NOT NULL DEFAULT 0,
    latency_s REAL NOT NULL DEFAULT 0,
    error TEXT,
    confidence REAL,
    text_tokens_estimate INTEGER,      -- the prompt's text and images as mutators.llm.types.PromptSize counts them
    image_tokens_estimate INTEGER,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY,
    time REAL NOT NULL,
    kind TEXT NOT NULL,
    island INTEGER,
    program_id INTEGER,
    message TEXT NOT NULL,
    detail TEXT                        -- JSON
);
CREATE TABLE IF NOT EXISTS island_history (
    id INTEGER PRIMARY KEY,
    time REAL NOT NULL,
    island INTEGER NOT NULL,
    generation INTEGER NOT NULL,       -- children decided on the island so far
    members TEXT NOT NULL,             -- JSON list of program ids
    best INTEGER,                      -- the island's confirmed best
    archive TEXT NOT NULL,             -- JSON: descriptor -> program id
    run_best INTEGER                   -- the run's best over every island's best, after this change
);
CREATE TABLE IF NOT EXISTS state (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
"""


@dataclass(frozen=True)
class EvaluationRow:
    program_id: int
    split: str
    seed: int
    success: bool
    steps: int
    best_staged_reward: float
    failure_mode: str | None


TABLES = ("programs", "evaluations", "calls", "events", "island_history", "state")
REQUIRED_TABLES = ("programs", "evaluations", "events", "state")  # every run has had these


class NotARunDatabase(ValueError):
    """A file that is not an evo-aor run database; str is one line."""


@contextmanager
def read_only(path: str | Path) -> Iterator[sqlite3.Connection]:
    """A read-only connection to a run database, safe while a search is still writing it."""
    connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    connection.row_factory = sqlite3.Row
    try:
        yield connection
    finally:
        connection.close()


def tables_of(connection: sqlite3.Connection) -> set[str]:
    return {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


def check_run_database(path: Path) -> None:
    """Refuse a file that is not an evo-aor run database, before anything writes to it."""
    try:
        with read_only(path) as connection:
            tables = tables_of(connection)
    except sqlite3.DatabaseError as error:
        raise NotARunDatabase(f"{path} is not a readable run database ({error})") from None
    missing = set(REQUIRED_TABLES) - tables
    if missing:
        raise NotARunDatabase(f"{path} is not an evo-aor run database (no {', '.join(sorted(missing))} table)")


def recorded_replies(path: Path) -> list[dict]:
    """The LLM replies recorded in a run database, in call order, each with its request's kind."""
    with read_only(path) as connection:
        rows = connection.execute("SELECT kind, reply FROM calls ORDER BY id").fetchall()
    return [json.loads(reply) | {"kind": kind} for kind, reply in rows if reply]


def recorded_outcome(path: Path, program_id: int, split: str, seed: int) -> dict | None:
    """The full EpisodeOutcome JSON of one recorded episode."""
    with read_only(path) as connection:
        row = connection.execute(
            "SELECT outcome FROM evaluations WHERE program_id = ? AND split = ? AND seed = ?", (program_id, split, seed)
        ).fetchone()
    return None if row is None else json.loads(row[0])


class RunDatabase:
    """Thin, explicit access to a run's SQLite file; every write is its own transaction."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        # check_same_thread: only the thread that opened it may use it (proposal threads get plain data).
        self._connection = sqlite3.connect(self.path, timeout=30, isolation_level=None, check_same_thread=True)
        self._connection.row_factory = sqlite3.Row
        self._connection.execute("PRAGMA journal_mode=WAL")
        self._connection.execute("PRAGMA synchronous=NORMAL")
        self._connection.executescript(SCHEMA)
        self._add_missing_columns()
        self._depth = 0
        self._island_rows: dict[int, tuple] | None = None  # the last island_history row per island

    def _add_missing_columns(self) -> None:
        """Columns added since a run was made (its database is otherwise read as it is)."""
        have = {row[1] for row in self._connection.execute("PRAGMA table_info(calls)")}
        for column in ("text_tokens_estimate", "image_tokens_estimate"):
            if column not in have:
                self._connection.execute(f"ALTER TABLE calls ADD COLUMN {column} INTEGER")

    def close(self) -> None:
        self._connection.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """Group writes so they land together or not at all; nests."""
        if self._depth == 0:
            self._connection.execute("BEGIN IMMEDIATE")
        self._depth += 1
        try:
            yield self._connection
        except BaseException:
            self._depth -= 1
            if self._depth == 0:
                self._connection.execute("ROLLBACK")
            raise
        self._depth -= 1
        if self._depth == 0:
            self._connection.execute("COMMIT")

    # -- writes ----------------------------------------------------------------------------

    def add_program(self, **fields) -> int:
        fields = {"created": time.time(), "migrant": 0, **fields}
        fields["parent_ids"] = json.dumps(fields.get("parent_ids", []))
        if fields.get("diagnosis") is not None:
            fields["diagnosis"] = json.dumps(fields["diagnosis"])
        columns = ", ".join(fields)
        marks = ", ".join("?" for _ in fields)
        with self.transaction() as db:
            cursor = db.execute(f"INSERT INTO programs ({columns}) VALUES ({marks})", list(fields.values()))
        return int(cursor.lastrowid)

    def update_program(self, program_id: int, **fields) -> None:
        assignments = ", ".join(f"{key} = ?" for key in fields)
        with self.transaction() as db:
            db.execute(f"UPDATE programs SET {assignments} WHERE id = ?", [*fields.values(), program_id])

    def add_evaluation(self, program_id: int, split: str, outcome) -> bool:
        """Record one episode; False if that (program, split, seed) was already recorded."""
        with self.transaction() as db:
            cursor = db.execute(
                "INSERT OR IGNORE INTO evaluations (program_id, split, seed, success, steps, best_staged_reward,"
                " failure_mode, failure, wall_s, outcome, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    program_id,
                    split,
                    outcome.seed,
                    int(outcome.success),
                    outcome.steps,
                    outcome.best_staged_reward,
                    outcome.failure_mode,
                    outcome.failure,
                    outcome.wall_s,
                    outcome.to_json(),
                    time.time(),
                ),
            )
        return cursor.rowcount == 1

    def add_call(self, **fields) -> int:
        fields = {"created": time.time(), **fields}
        for key in ("prompt", "reply"):
            if key in fields and not isinstance(fields[key], str) and fields[key] is not None:
                fields[key] = json.dumps(fields[key], default=str)
        columns = ", ".join(fields)
        marks = ", ".join("?" for _ in fields)
        with self.transaction() as db:
            cursor = db.execute(f"INSERT INTO calls ({columns}) VALUES ({marks})", list(fields.values()))
        return int(cursor.lastrowid)

    def link_calls(self, call_ids: list[int], program_id: int) -> None:
        with self.transaction() as db:
            db.executemany("UPDATE calls SET program_id = ? WHERE id = ?", [(program_id, c) for c in call_ids])

    def add_event(
        self, kind: str, message: str, island: int | None = None, program_id: int | None = None, **detail
    ) -> None:
        with self.transaction() as db:
            db.execute(
                "INSERT INTO events (time, kind, island, program_id, message, detail) VALUES (?, ?, ?, ?, ?, ?)",
                (time.time(), kind, island, program_id, message, json.dumps(detail, default=str)),
            )

    def put_state(self, key: str, value) -> None:
        with self.transaction() as db:
            db.execute("INSERT OR REPLACE INTO state (key, value) VALUES (?, ?)", (key, json.dumps(value)))

    def record_islands(self, islands, run_best: int | None) -> None:
        """A row per island whose members, best or archive (or the run's best) changed since its last
        row: the history of island populations that analysis reads instead of re-deriving it."""
        if self._island_rows is None:
            last = self._connection.execute(
                "SELECT * FROM island_history WHERE id IN (SELECT MAX(id) FROM island_history GROUP BY island)"
            ).fetchall()
            self._island_rows = {r["island"]: tuple(r)[2:] for r in last}
        for island in islands:
            members, archive = json.dumps(island.members), json.dumps(island.archive, sort_keys=True)
            row = (island.index, island.generation, members, island.best, archive, run_best)
            if self._island_rows.get(island.index) == row:
                continue
            with self.transaction() as db:
                db.execute(
                    "INSERT INTO island_history (time, island, generation, members, best, archive, run_best)"
                    " VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (time.time(), *row),
                )
            self._island_rows[island.index] = row

    # -- reads -----------------------------------------------------------------------------

    def get_state(self, key: str, default=None):
        row = self._connection.execute("SELECT value FROM state WHERE key = ?", (key,)).fetchone()
        return default if row is None else json.loads(row["value"])

    def programs(self) -> list[sqlite3.Row]:
        return self._connection.execute("SELECT * FROM programs ORDER BY id").fetchall()

    def program(self, program_id: int) -> sqlite3.Row:
        row = self._connection.execute("SELECT * FROM programs WHERE id = ?", (program_id,)).fetchone()
        if row is None:
            raise KeyError(f"no program {program_id}")
        return row

    def evaluations(self, program_id: int | None = None) -> list[EvaluationRow]:
        query = "SELECT program_id, split, seed, success, steps, best_staged_reward, failure_mode FROM evaluations"
        rows = (
            self._connection.execute(query + " WHERE program_id = ? ORDER BY id", (program_id,))
            if program_id is not None
            else self._connection.execute(query + " ORDER BY id")
        )
        return [
            EvaluationRow(
                r["program_id"],
                r["split"],
                r["seed"],
                bool(r["success"]),
                r["steps"],
                r["best_staged_reward"],
                r["failure_mode"],
            )
            for r in rows
        ]

    def outcome(self, program_id: int, split: str, seed: int) -> dict | None:
        row = self._connection.execute(
            "SELECT outcome FROM evaluations WHERE program_id = ? AND split = ? AND seed = ?",
            (program_id, split, seed),
        ).fetchone()
        return None if row is None else json.loads(row["outcome"])

    def count(self, table: str, where: str = "1", params: tuple = ()) -> int:
        return int(self._connection.execute(f"SELECT COUNT(*) FROM {table} WHERE {where}", params).fetchone()[0])

    def call_totals(self) -> dict[str, float]:
        """LLM calls of the run: how many, their tokens and their cost."""
        row = self._connection.execute(
            "SELECT COUNT(*) AS calls, COALESCE(SUM(input_tokens), 0) AS input_tokens,"
            " COALESCE(SUM(output_tokens), 0) AS output_tokens, COALESCE(SUM(cache_read_tokens), 0)"
            " AS cache_read_tokens, COALESCE(SUM(cache_write_tokens), 0) AS cache_write_tokens,"
            " COALESCE(SUM(cost_usd), 0) AS cost_usd FROM calls"
        ).fetchone()
        return dict(row)

    def prompt_sizes(self) -> dict[str, dict[str, float]]:
        """Per request kind: calls, mean estimated prompt tokens (text, images) and mean input tokens
        the API reported (uncached, cache reads and writes together; 0 where a backend reports none)."""
        rows = self._connection.execute(
            "SELECT kind, COUNT(*) AS calls, AVG(text_tokens_estimate) AS text_tokens,"
            " AVG(image_tokens_estimate) AS image_tokens,"
            " AVG(input_tokens + cache_read_tokens + cache_write_tokens) AS reported_input_tokens"
            " FROM calls GROUP BY kind ORDER BY kind"
        ).fetchall()
        sizes = {}
        for row in rows:
            values = dict(row)
            sizes[values.pop("kind")] = values
        return sizes

    def total_cost(self) -> float:
        return float(self._connection.execute("SELECT COALESCE(SUM(cost_usd), 0) FROM calls").fetchone()[0])

    def calls(self) -> list[sqlite3.Row]:
        return self._connection.execute("SELECT * FROM calls ORDER BY id").fetchall()

    def events(self) -> list[sqlite3.Row]:
        return self._connection.execute("SELECT * FROM events ORDER BY id").fetchall()

    def events_after(self, event_id: int) -> list[sqlite3.Row]:
        return self._connection.execute("SELECT * FROM events WHERE id > ? ORDER BY id", (event_id,)).fetchall()

    def last_event_id(self) -> int:
        return int(self._connection.execute("SELECT COALESCE(MAX(id), 0) FROM events").fetchone()[0])
