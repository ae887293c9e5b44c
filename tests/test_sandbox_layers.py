"""Every sandbox layer is required: a machine that lacks one (made so for real by tests/weakened.py:
CAP_SYS_ADMIN dropped, so no network namespace; a seccomp filter first, so no Landlock) refuses
evaluation and search with one line per missing layer and exit code 2, writing nothing, unless
`--allow-weaker-sandbox` names the layer; then the run's config, summary, report and every outcome
record it."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys

import pytest
from engine_support import ISLANDS_DIR, small
from support import ISLANDS, TESTS

from evo_aor.sandbox.client import PACKAGE_PARENT

WEAKENED = str(TESTS / "weakened.py")
GRASP = str(ISLANDS / "lift" / "grasp.py")
NETNS_LINE = (
    "sandbox: netns (empty network namespace) is missing: unavailable: unshare(CLONE_NEWNET): Operation not permitted; "
)
LANDLOCK_LINE = "sandbox: landlock (Landlock file-system rules) is missing: unavailable: "


def weakened(layers: list[str], args: list[str], cwd, timeout: float = 300) -> subprocess.CompletedProcess:
    """`python ARGS` on a machine without `layers`, as a user would run it."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANTHROPIC_")} | {"PYTHONPATH": PACKAGE_PARENT}
    return subprocess.run(
        [sys.executable, WEAKENED, *layers, "--", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
    )


def test_evaluate_refuses_a_machine_without_network_namespaces(tmp_path):
    out = tmp_path / "out.json"
    args = ["-m", "evo_aor.evaluate", GRASP, "--task", "lift", "--seeds", "0:2", "--horizon", "5"]
    done = weakened(["netns"], [*args, "--json", str(out)], tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert NETNS_LINE + "not accepted" in lines
    assert lines[-1] == (
        "error: refusing to run programs with weaker isolation (netns missing); "
        "pass --allow-weaker-sandbox netns to accept it"
    )
    assert not any("landlock" in line or "seccomp" in line for line in lines)  # only the one missing
    assert not out.exists()


def test_evaluate_with_the_flag_runs_and_records_the_missing_layer_everywhere(tmp_path):
    out = tmp_path / "out.json"
    args = ["-m", "evo_aor.evaluate", GRASP, "--task", "lift", "--seeds", "0:2", "--horizon", "5", "--workers", "1"]
    done = weakened(["netns"], [*args, "--json", str(out), "--allow-weaker-sandbox", "netns"], tmp_path)
    assert done.returncode == 0, done.stderr
    assert NETNS_LINE + "accepted by --allow-weaker-sandbox" in done.stderr.splitlines()
    assert "sandbox: weaker isolation accepted: netns (unavailable: unshare(CLONE_NEWNET)" in done.stdout
    result = json.loads(out.read_text())
    assert list(result["weaker_sandbox"]) == ["netns"]
    for episode in result["episodes"]:
        outcome = episode["outcome"]
        assert list(outcome["weaker_sandbox"]) == ["netns"] and outcome["steps"] == 5
        assert outcome["jail"]["netns"].startswith("unavailable") and outcome["jail"]["landlock"] == "on"


SEARCH_FLAGS = [
    "--mutator", "tune", "--islands", "1", "--budget", "1", "--workers", "1", "--search-seeds", "1",
    "--cascade-seeds", "1", "--selection-seeds", "0", "--held-out-seeds", "1", "--horizon", "20",
    "--islands-dir", str(ISLANDS_DIR),
]  # fmt: skip


def test_search_refuses_a_machine_without_landlock_and_writes_nothing(tmp_path):
    run = tmp_path / "run"
    done = weakened(["landlock"], ["-m", "evo_aor.search", "lift", *SEARCH_FLAGS, "--out", str(run)], tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert any(line.startswith(LANDLOCK_LINE) and line.endswith("; not accepted") for line in lines), lines
    assert lines[-1].endswith("pass --allow-weaker-sandbox landlock to accept it")
    assert not run.exists() and not (tmp_path / "results").exists()


@pytest.mark.slow
def test_search_with_the_flag_records_it_in_config_events_summary_report_and_outcomes(tmp_path):
    from evo_aor import analysis, report
    from evo_aor.cli import run_cli
    from evo_aor.runs.results import load

    run = tmp_path / "run"
    args = ["-m", "evo_aor.search", "lift", *SEARCH_FLAGS, "--out", str(run), "--allow-weaker-sandbox", "landlock"]
    done = weakened(["landlock"], args, tmp_path, timeout=600)
    assert done.returncode == 0, done.stderr
    assert any(line.startswith(LANDLOCK_LINE) and line.endswith("accepted by --allow-weaker-sandbox") for line in
               done.stderr.splitlines())  # fmt: skip
    assert "sandbox: weaker isolation accepted: landlock (unavailable: " in done.stderr  # the summary line
    assert 'allow_weaker_sandbox = "landlock"' in (run / "config.toml").read_text()
    loaded = load(run)
    settings = dict(zip(analysis.settings(loaded).iloc[:, 0], analysis.settings(loaded)["value"], strict=True))
    assert settings["sandbox"].startswith("--allow-weaker-sandbox landlock: weaker isolation accepted: landlock (")
    assert "sandbox" in set(loaded.events["kind"])
    assert run_cli(report.main, [str(run), "--failures", "0"]) == 0
    page = (run / "report.html").read_text()
    assert "<dt>sandbox</dt><dd>--allow-weaker-sandbox landlock: weaker isolation accepted: landlock (" in page
    with sqlite3.connect(run / "run.sqlite") as db:
        outcomes = [json.loads(row[0]) for row in db.execute("SELECT outcome FROM evaluations")]
    assert len(outcomes) >= 4  # two founders' search seeds, and the best's held-out seed
    assert all(list(o["weaker_sandbox"]) == ["landlock"] and o["jail"]["netns"] == "on" for o in outcomes)


API_CALL = """
import json, sys
from evo_aor.errors import SandboxRefused
from evo_aor.search import run
from engine_support import small
try:
    run(small(islands=1, budget=1, workers=1, held_out_seeds=0), out=sys.argv[1], quiet=True)
except SandboxRefused as refused:
    print(json.dumps({"lines": refused.lines, "message": str(refused)}))
"""


def test_the_python_api_refuses_too(tmp_path):
    run = tmp_path / "run"
    env_path = f"{PACKAGE_PARENT}:{TESTS}"
    done = subprocess.run(
        [sys.executable, WEAKENED, "netns", "--", "-c", API_CALL, str(run)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={k: v for k, v in os.environ.items() if not k.startswith("ANTHROPIC_")} | {"PYTHONPATH": env_path},
    )
    refused = json.loads(done.stdout.strip().splitlines()[-1])
    assert refused["lines"] == [NETNS_LINE + "not accepted"]
    assert "pass --allow-weaker-sandbox netns" in refused["message"]
    assert not run.exists()


EPISODE_CALL = """
import json, sys
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig
source = open(sys.argv[1]).read().replace("STRATEGY =", "while True:\\n    pass\\nSTRATEGY =", 1)
outcome = run_episode(source, "lift", 0, EpisodeConfig(horizon=5))
print(json.dumps({"mode": outcome.failure_mode, "failure": outcome.failure, "steps": outcome.steps}))
"""


def test_an_episode_on_a_machine_without_a_layer_never_runs_the_program(tmp_path):
    """The runner checks the jail report before it sends the program: this one would hang in its
    module body (a `timeout`) if it ran at all."""
    done = weakened(["landlock"], ["-c", EPISODE_CALL, GRASP], tmp_path)
    outcome = json.loads(done.stdout.strip().splitlines()[-1])
    assert outcome["mode"] == "sandbox" and outcome["steps"] == 0
    assert outcome["failure"].startswith("sandbox layer(s) missing in the policy process: landlock (unavailable: ")
    assert outcome["failure"].endswith("--allow-weaker-sandbox landlock accepts weaker isolation")


def test_unknown_layer_names_are_input_errors(tmp_path, capsys):
    from evo_aor.cli import run_cli
    from evo_aor.evaluate import main as evaluate_main
    from evo_aor.search import main as search_main

    assert run_cli(evaluate_main, [GRASP, "--task", "lift", "--allow-weaker-sandbox", "netns,bubble"]) == 2
    assert "unknown sandbox layer(s) bubble (known: rlimits, netns, landlock, seccomp, env)" in capsys.readouterr().err
    assert run_cli(search_main, ["lift", "--allow-weaker-sandbox", "all", "--out", str(tmp_path / "r")]) == 2
    assert "allow_weaker_sandbox: unknown sandbox layer(s) all" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    small(allow_weaker_sandbox="netns, landlock")  # a config file may space them


def test_the_jail_reports_every_layer_for_the_runner_to_check():
    """The layers reported are exactly those required, so a new one cannot go unchecked."""
    from evo_aor.sandbox.client import probe_layers
    from evo_aor.sandbox.layers import LAYERS

    assert probe_layers() == dict.fromkeys(LAYERS, "on")  # a real policy process on this machine


ENGINE_CALL = """
import json, sqlite3, sys
from engine_support import ScriptedMutator, run_engine, small
from evo_aor.errors import SandboxRefused
try:
    run_engine(small(islands=1, budget=1, workers=1, held_out_seeds=0), ScriptedMutator(lambda c: None), sys.argv[1])
except SandboxRefused as refused:
    with sqlite3.connect(sys.argv[1] + "/run.sqlite") as db:
        recorded = db.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
    print(json.dumps({"lines": refused.lines, "recorded": recorded}))
"""


def test_an_engine_whose_worker_lacks_a_layer_stops_and_records_nothing(tmp_path):
    """Past the search's check (a worker that joined later, say): the first episode back says so and
    the engine stops as after a kill, with no 0-step failure recorded for a resume to trust."""
    done = subprocess.run(
        [sys.executable, WEAKENED, "netns", "--", "-c", ENGINE_CALL, str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={k: v for k, v in os.environ.items() if not k.startswith("ANTHROPIC_")}
        | {"PYTHONPATH": f"{PACKAGE_PARENT}:{TESTS}"},
    )
    stopped = json.loads(done.stdout.strip().splitlines()[-1])
    assert stopped["recorded"] == 0
    (line,) = stopped["lines"]
    assert line.startswith("sandbox: worker process ") and "netns (unavailable: unshare(CLONE_NEWNET)" in line
