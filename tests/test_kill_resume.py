"""Ten SIGKILLs at random moments of a run (each after the launch it kills has made progress of its
own), each followed by a resume: exactly ten kills and ten resumes, nothing lost, nothing twice, exact
budgets, and (one worker, replayed LLM replies: a deterministic run) the same best program as an
uninterrupted run. Slow (about three minutes): `python -m pytest -m slow tests/test_kill_resume.py`."""

from __future__ import annotations

import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from engine_support import blind_variant, grasp_variant, small
from llm_server import MessagesServer, Scripted

from evo_aor.config import SearchConfig
from evo_aor.search import run as search

pytestmark = pytest.mark.slow

BUDGET = 6


def reply(code: str, n: int) -> Scripted:
    return Scripted(
        {"diagnosis": [f"attempt_{n}"], "reasoning": "r", "strategy": f"variant {n}", "confidence": 0.5, "code": code}
    )


def variants() -> list[str]:
    return [v for i in range(3) for v in (grasp_variant(16 + i), blind_variant(9 + i))]


def config(**changes) -> SearchConfig:
    settings = dict(mutator="llm", budget=BUDGET, workers=1, held_out_seeds=0, migration_every=2, failure_episodes=1)
    return small(**(settings | changes))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A run whose LLM replies (scripted, via the real SDK) the replays below play back."""
    tmp = tmp_path_factory.mktemp("recorded")
    server = MessagesServer().start()
    server.script(*[reply(code, n) for n, code in enumerate(variants())])
    patch = pytest.MonkeyPatch()
    patch.setenv("ANTHROPIC_BASE_URL", server.url)
    patch.setenv("ANTHROPIC_API_KEY", "sk-ant-test")
    try:
        search(config(), out=tmp / "source", quiet=True)
    finally:
        patch.undo()
        server.stop()
    return tmp / "source"


def toml(path, settings: SearchConfig) -> None:
    path.write_text(settings.to_toml())


def table(run, query):
    with sqlite3.connect(run / "run.sqlite", timeout=10) as db:
        return db.execute(query).fetchall()


def best_hash(run) -> str:
    (row,) = table(run, "SELECT value FROM state WHERE key = 'engine'")
    islands = json.loads(row[0])["islands"]
    bests = [i["best"] for i in islands if i["best"] is not None]
    hashes = dict(table(run, "SELECT id, code_hash FROM programs"))
    scores = {}
    for best in bests:
        (origin,) = table(run, f"SELECT COALESCE(origin_id, id) FROM programs WHERE id = {best}")[0]
        scores[best] = table(
            run,
            f"SELECT SUM(success), COUNT(*) FROM evaluations WHERE program_id = {origin} "
            "AND split IN ('search', 'selection')",
        )[0]
    winner = max(bests, key=lambda b: (scores[b][0] / scores[b][1], b))
    return hashes[winner]


KILLS = 10


def progress(run) -> int:
    """Evaluations and LLM calls recorded so far (0 before the database exists)."""
    if not (run / "run.sqlite").exists():
        return 0
    return table(run, "SELECT (SELECT COUNT(*) FROM evaluations) + (SELECT COUNT(*) FROM calls)")[0][0]


def engine_starts(run) -> int:
    """How many times an engine has started on this run: the first start, then each resume."""
    if not (run / "run.sqlite").exists():
        return 0
    return table(run, "SELECT COUNT(*) FROM events WHERE kind IN ('start', 'resume')")[0][0]


def wait_until(run, process, starts: int, beyond: int, timeout_s: float = 180) -> None:
    """Until the run's engine has started `starts` times and recorded more than `beyond` results."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        try:
            if engine_starts(run) == starts and progress(run) > beyond:
                return
        except sqlite3.OperationalError:  # the database is being created or written
            pass
        time.sleep(0.1)
    raise AssertionError(f"no progress within {timeout_s:g} s (search exit code {process.poll()})")


def test_ten_kills_and_resumes_match_an_uninterrupted_replay(recorded, tmp_path):
    replay = config(llm=f"replay:{recorded}")
    straight = tmp_path / "straight"
    search(replay, out=straight, quiet=True)

    settings = tmp_path / "replay.toml"
    toml(settings, replay)
    killed = tmp_path / "killed"
    rng = random.Random(7)
    args = ["lift", "--config", str(settings), "--out", str(killed)]
    kills = 0
    for launch in range(KILLS):
        process = subprocess.Popen(
            [sys.executable, "-m", "evo_aor.search", *args, "--quiet"],
            start_new_session=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            # Each kill lands mid-run: once this launch's engine has started (or resumed) and made
            # progress of its own, at a random moment after that.
            before = progress(killed)
            wait_until(killed, process, starts=launch + 1, beyond=before)
            time.sleep(rng.uniform(0.0, 3.0))
            assert process.poll() is None, f"launch {launch + 1} finished before its kill: the run is too short"
            os.killpg(process.pid, signal.SIGKILL)
            kills += 1
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=60)
        args = ["--resume", str(killed)]
    final = subprocess.run(
        [sys.executable, "-m", "evo_aor.search", *args, "--quiet"], capture_output=True, text=True, timeout=600
    )
    assert final.returncode == 0, final.stderr

    assert kills == KILLS
    resumes = table(killed, "SELECT COUNT(*) FROM events WHERE kind = 'resume'")[0][0]
    assert resumes == KILLS  # every kill was followed by a resume (the last one is the final run)
    assert table(killed, "SELECT COUNT(*) FROM events WHERE kind = 'budget'")[0][0] == 1
    evaluations = table(killed, "SELECT program_id, split, seed FROM evaluations")
    assert len(evaluations) == len(set(evaluations))
    children = table(
        killed, "SELECT COUNT(*) FROM programs WHERE mutation_kind NOT IN ('founder', 'migration', 'reseed')"
    )[0][0]
    dropped = table(killed, "SELECT COUNT(*) FROM events WHERE kind IN ('dropped', 'rejection')")[0][0]
    assert children + dropped == BUDGET
    assert table(killed, "SELECT COUNT(*) FROM calls")[0][0] == table(straight, "SELECT COUNT(*) FROM calls")[0][0]
    by_hash = "SELECT p.code_hash, e.split, e.seed, e.success FROM evaluations e JOIN programs p ON p.id = e.program_id"
    assert sorted(table(killed, by_hash)) == sorted(table(straight, by_hash))
    assert best_hash(killed) == best_hash(straight)
