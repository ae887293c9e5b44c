"""Evaluation over seeds on real joblib workers, and the evaluate CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from support import ISLANDS, PROGRAMS, fixture_program

from evo_aor.cli import run_cli
from evo_aor.evaluate import ProgramRejected, evaluate, main
from evo_aor.sim.episode_config import EpisodeConfig


def test_evaluate_scores_seeds_on_two_workers_with_a_wilson_interval():
    config = EpisodeConfig(horizon=120, record_trace=False)
    evaluation = evaluate(fixture_program("grasp"), "lift", [3, 1, 2], workers=2, config=config)
    assert [o.seed for o in evaluation.outcomes] == [1, 2, 3]
    assert evaluation.score.successes == 3 and evaluation.n == 3
    low, high = evaluation.score.interval
    assert 0.4 < low < 0.5 and high == 1.0
    assert len({o.worker_pid for o in evaluation.outcomes}) == 2


def test_a_program_that_fails_its_smoke_step_is_rejected_before_any_episode():
    broken = fixture_program("blind").source.replace(
        'return {"eef_pos": obs.eef_pos, "step": obs.step}', "return undefined_name"
    )
    with pytest.raises(ProgramRejected, match="NameError"):
        evaluate(broken, "lift", [0, 1], workers=1, config=EpisodeConfig(horizon=5))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["{p}", "--task", "stak"], "unknown task 'stak'"),
        (["/nonexistent/prog.py", "--task", "lift"], "no such program file"),
        (["{p}", "--task", "lift", "--seeds", "5:2"], "bad seed range"),
        (["{p}", "--task", "lift", "--seeds", "-3"], "bad seeds"),
        (["{p}", "--task", "lift", "--seeds", "a:b"], "bad seeds"),
        (["{p}", "--task", "lift", "--workers", "0"], "--workers must be at least 1"),
        (["{p}", "--task", "lift", "--physics", "fast"], "unknown physics 'fast' (known: lean, robosuite)"),
        (["{bad}", "--task", "lift"], "import of 'os' is not allowed"),
        (["{p}", "--task", "wipe"], "program rejected: first step raised ValueError: action has 7 numbers, expected 6"),
    ],
)
def test_bad_input_gives_one_line_and_exit_code_2(args, message, tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text(fixture_program("blind").source.replace('STRATEGY = "', 'import os\nSTRATEGY = "'))
    argv = [a.format(p=ISLANDS / "lift" / "blind.py", bad=bad) for a in args]
    assert run_cli(main, argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err


def test_cli_prints_a_table_and_writes_the_json(tmp_path):
    out = tmp_path / "result.json"
    completed = subprocess.run(
        [
            sys.executable,
            "-m",
            "evo_aor.evaluate",
            str(ISLANDS / "lift" / "blind.py"),
            "--task",
            "lift",
            "--seeds",
            "7100000:7100003",
            "--workers",
            "2",
            "--horizon",
            "20",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    assert "success 0/3 = 0%" in completed.stdout
    data = json.loads(out.read_text())
    assert data["n"] == 3 and data["successes"] == 0 and data["success_rate"] == 0.0
    assert data["ci_low"] == 0.0 and 0.5 < data["ci_high"] < 0.6
    assert [e["seed"] for e in data["episodes"]] == [7100000, 7100001, 7100002]
    assert all(e["success"] is False and e["steps"] > 0 and "done" in e["failure"] for e in data["episodes"])


def test_cli_scores_a_program_on_a_task_without_a_gripper(tmp_path, capsys):
    out = tmp_path / "result.json"
    argv = [str(PROGRAMS / "sweep.py"), "--task", "wipe", "--seeds", "0:2", "--workers", "2", "--horizon", "3"]
    assert run_cli(main, [*argv, "--json", str(out)]) == 0
    assert "success 0/2 = 0%" in capsys.readouterr().out
    episodes = json.loads(out.read_text())["episodes"]
    assert [e["steps"] for e in episodes] == [3, 3] and {e["failure_mode"] for e in episodes} == {"never_reached"}
