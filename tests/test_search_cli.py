"""The search CLI: bad input is one line and exit code 2 with nothing written; kill -9 and resume."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from engine_support import ISLANDS_DIR

from evo_aor.cli import run_cli
from evo_aor.config import ConfigError
from evo_aor.search import main

SMALL_TOML = f"""
task = "lift"
islands = 2
mutator = "tune"
budget = 4
search_seeds = 3
cascade_seeds = 1
selection_seeds = 1
held_out_seeds = 0
horizon = 90
islands_dir = "{ISLANDS_DIR}"
"""


def fails_cleanly(argv, capsys, message):
    assert run_cli(main, argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: ") and message in err, err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["stak"], "unknown task 'stak'"),
        (["lift", "--budget", "0"], "budget must be a positive integer"),
        (["lift", "--islands", "-2"], "islands must be a positive integer"),
        (["lift", "--mutator", "genetic"], "unknown mutator 'genetic'"),
        (["lift", "--backend", "spark"], "unknown backend 'spark'"),
        (["lift", "--backend", "dask"], "needs --scheduler"),
        (["lift", "--cascade-seeds", "20"], "cascade_seeds (20) cannot exceed search_seeds (16)"),
        (["lift", "--llm", "openai"], "unknown llm backend"),
        (["lift", "--physics", "fast"], "unknown physics 'fast'"),
    ],
)
def test_bad_values_fail_with_one_line_and_write_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    fails_cleanly([*argv, "--out", str(out)], capsys, message)
    assert not out.exists()


def test_empty_islands_folder_unknown_config_key_and_missing_run(tmp_path, capsys):
    (tmp_path / "islands" / "lift").mkdir(parents=True)
    out = tmp_path / "run"
    fails_cleanly(["lift", "--islands-dir", str(tmp_path / "islands"), "--out", str(out)], capsys, "no seed programs")
    bad = tmp_path / "bad.toml"
    bad.write_text('task = "lift"\nbudgett = 3\n')
    fails_cleanly(["lift", "--config", str(bad), "--out", str(out)], capsys, "unknown key(s)")
    fails_cleanly(["--resume", str(tmp_path / "nope")], capsys, "no such run directory")
    (tmp_path / "notarun").mkdir()
    fails_cleanly(["--resume", str(tmp_path / "notarun")], capsys, "is not an evo-aor run")
    assert not out.exists()


def start_search(args, cwd):
    return subprocess.Popen(
        [sys.executable, "-m", "evo_aor.search", *args, "--quiet"],
        cwd=cwd,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def evaluations(run):
    try:
        with sqlite3.connect(run / "run.sqlite", timeout=5) as db:
            return db.execute("SELECT program_id, split, seed FROM evaluations").fetchall()
    except sqlite3.OperationalError:
        return []


@pytest.mark.slow
def test_kill_9_then_resume_loses_and_duplicates_nothing(tmp_path, capsys):
    config = tmp_path / "small.toml"
    config.write_text(SMALL_TOML)
    run = tmp_path / "run"
    process = start_search(["lift", "--config", str(config), "--out", str(run)], tmp_path)
    deadline = time.monotonic() + 240
    while len(evaluations(run)) < 7 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=60)
    before = evaluations(run)
    assert len(before) >= 7

    # A resume must use the run's own config: a different budget or task is refused, nothing touched.
    fails_cleanly(["--resume", str(run), "--budget", "9"], capsys, "drop budget")
    fails_cleanly(["stack", "--resume", str(run)], capsys, "is a lift run, not stack")
    assert evaluations(run) == before

    resumed = start_search(["--resume", str(run)], tmp_path)
    _, err = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, err
    after = evaluations(run)
    assert set(before) <= set(after) and len(after) == len(set(after))  # nothing lost, nothing twice
    with sqlite3.connect(run / "run.sqlite") as db:
        children = db.execute(
            "SELECT id, status FROM programs WHERE mutation_kind NOT IN ('founder', 'migration', 'reseed')"
        ).fetchall()
        per_program = dict(
            db.execute(
                "SELECT program_id, COUNT(*) FROM evaluations WHERE split = 'search' GROUP BY program_id"
            ).fetchall()
        )
        resumes = db.execute("SELECT COUNT(*) FROM events WHERE kind = 'resume'").fetchone()[0]
    assert len(children) == 4  # the budget, exactly
    assert resumes == 1
    for program_id, status in children:
        expected = {"evaluated": 3, "stopped": 1, "duplicate": 0, "rejected": None}[status]
        if expected is not None:
            assert per_program.get(program_id, 0) == expected, (program_id, status)

    # Resuming a finished run runs nothing and says so.
    again = subprocess.run(
        [sys.executable, "-m", "evo_aor.search", "--resume", str(run)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr
    assert "no episodes this session" in again.stderr
    assert evaluations(run) == after


def test_a_corrupt_or_foreign_run_directory_is_refused_untouched(tmp_path, capsys):
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "config.toml").write_text(SMALL_TOML)
    (corrupt / "run.sqlite").write_bytes(b"this is not a database" * 100)
    fails_cleanly(["--resume", str(corrupt)], capsys, "not a readable run database")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.toml").write_text(SMALL_TOML)
    with sqlite3.connect(foreign / "run.sqlite") as db:
        db.execute("CREATE TABLE notes (text TEXT)")
    before = (foreign / "run.sqlite").read_bytes()
    fails_cleanly(["--resume", str(foreign)], capsys, "not an evo-aor run database")
    assert (foreign / "run.sqlite").read_bytes() == before
    (foreign / "config.toml").write_text("budget = [")
    fails_cleanly(["--resume", str(foreign)], capsys, "cannot read config")


@pytest.mark.slow
def test_a_search_writes_nothing_outside_its_run_directory(tmp_path):
    work, temp = tmp_path / "work", tmp_path / "tmp"
    work.mkdir()
    temp.mkdir()
    config = tmp_path / "small.toml"
    config.write_text(SMALL_TOML.replace("budget = 4", "budget = 1"))
    environment = {**os.environ, "TMPDIR": str(temp), "HOME": str(tmp_path / "home")}
    completed = subprocess.run(
        [sys.executable, "-m", "evo_aor.search", "lift", "--config", str(config), "--out", "run", "--quiet"],
        cwd=work,
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    assert sorted(p.name for p in work.iterdir()) == ["run"]
    leftovers = [p for p in temp.rglob("*") if p.is_file()]
    assert leftovers == []
    assert not (tmp_path / "home").exists()


def test_config_sections_group_flags_and_files_while_flat_keys_keep_working(tmp_path, capsys):
    from dataclasses import fields

    from evo_aor.config import SECTIONS, SearchConfig, load_config_file
    from evo_aor.search import _parser, config_from_args

    named = [name for names in SECTIONS.values() for name in names]
    assert sorted(named) == sorted(f.name for f in fields(SearchConfig))  # every setting in exactly one section
    assert not SECTIONS.keys() & set(named)  # a table's name is never a flat key's
    config = SearchConfig(task="lift", budget=3, evidence="paper", max_cost_usd=1.5)
    written = tmp_path / "sections.toml"
    written.write_text(config.to_toml())
    assert "[budgets]\nbudget = 3\nmax_cost_usd = 1.5\n" in written.read_text()
    assert SearchConfig(**load_config_file(written)) == config
    flat = tmp_path / "flat.toml"
    flat.write_text('task = "lift"\nbudget = 3\nevidence = "paper"\nmax_cost_usd = 1.5\n')
    assert SearchConfig(**load_config_file(flat)) == config
    mixed = tmp_path / "mixed.toml"
    mixed.write_text('budget = 3\n[prompt_evidence]\nevidence = "paper"\n')
    from_mixed = config_from_args(_parser().parse_args(["lift", "--mutator", "tune", "--config", str(mixed)]))
    assert from_mixed.evidence == "paper" and from_mixed.budget == 3
    misplaced = tmp_path / "misplaced.toml"
    misplaced.write_text("[budgets]\nworkers = 2\n")
    with pytest.raises(ConfigError, match=r"workers belongs in \[machine\]"):
        load_config_file(misplaced)
    with pytest.raises(SystemExit):
        _parser().parse_args(["--help"])
    help_text = capsys.readouterr().out
    assert "budgets settings:\n  --budget BUDGET" in help_text and "machine settings:" in help_text
