"""The llm mutator as users run it: `python -m evo_aor.search lift --mutator llm` with a key, the
default backend and model and two workers, against the loopback Messages API, as a subprocess.

The default-suite runs use fewer seeds and a shorter horizon than the defaults (the exact default
command, all 16 + 16 + 100 seeds, is the `slow` test); every other setting is the default: four
islands, two workers, the anthropic backend, claude-sonnet-5-5, two proposals in flight.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from llm_server import MessagesServer, Scripted
from support import TESTS

from evo_aor.runs.results import load

KEY = "sk-ant-default-path-not-a-secret"
REPO = TESTS.parent
SHORT = ["--search-seeds", "4", "--cascade-seeds", "2", "--selection-seeds", "2", "--held-out-seeds", "2"]
SHORT += ["--horizon", "120"]
PARAM = re.compile(r'"(\w+)": \(([-0-9.]+), ([-0-9.]+), ([-0-9.]+)\)')


def nudging_model(usage: dict | None = None) -> Callable[[dict], Scripted]:
    """A stand-in model that answers every request with a new, valid edit of the parent: the n-th
    request moves the first PARAMS value inside its bounds by a different step."""
    count = iter(range(1, 10_000))

    def respond(body: dict) -> Scripted:
        text = body["messages"][0]["content"][0]["text"]
        source = text.split("## The parent program\n```python\n", 1)[1].split("```", 1)[0]
        name, value, low, high = PARAM.search(source).groups()
        step = next(count)
        new = float(low) + (float(high) - float(low)) * ((0.37 * step) % 1.0)
        old = f'"{name}": ({value}, {low}, {high})'
        return Scripted(
            {
                "diagnosis": ["slow_approach"],
                "reasoning": "(1) no failures; (2) parameters; (3) retune the first constant.",
                "strategy": f"retune {name}",
                "confidence": 0.3,
                "edits": [{"search": old, "replace": f'"{name}": ({new:.4f}, {low}, {high})'}],
            },
            usage=usage,
        )

    return respond


def search_command(*args: str, key: str | None = KEY, base_url: str | None = None, cwd: Path, timeout: float = 900):
    """Run `python -m evo_aor.search ARGS` as a user would; returns (completed process, descendants' environs)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANTHROPIC_")}
    env["PYTHONPATH"] = str(REPO)
    if key is not None:
        env["ANTHROPIC_API_KEY"] = key
    if base_url is not None:
        env["ANTHROPIC_BASE_URL"] = base_url
    process = subprocess.Popen(
        [sys.executable, "-m", "evo_aor.search", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    environs: dict[int, str] = {}
    watcher = threading.Thread(target=_watch_descendants, args=(process, environs), daemon=True)
    watcher.start()
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    finally:
        process.kill()
        watcher.join(timeout=5)
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr), environs


def _watch_descendants(process: subprocess.Popen, environs: dict[int, str]) -> None:
    """Read the environment of every process the search starts (workers, policy processes)."""
    root_command = Path(f"/proc/{process.pid}/cmdline").read_bytes()
    while process.poll() is None:
        for pid in _descendants(process.pid):
            with contextlib.suppress(OSError):
                # Until it execs, a child forked from the search shows the search's own environment.
                if pid not in environs and Path(f"/proc/{pid}/cmdline").read_bytes() != root_command:
                    command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                    environ = Path(f"/proc/{pid}/environ").read_bytes().decode(errors="replace")
                    environs[pid] = f"{command}\n{environ}"
        time.sleep(0.2)


def _descendants(root: int) -> list[int]:
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = [], [root]
    while frontier:
        parent = frontier.pop()
        children = [pid for pid, ppid in parents.items() if ppid == parent]
        found += children
        frontier += children
    return found


def files_holding(folder: Path, secret: str) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file() and secret.encode() in p.read_bytes()]


@pytest.fixture
def api():
    server = MessagesServer(latency_s=3.0).start()
    server.responder = nudging_model()
    yield server
    server.stop()


def check_llm_run(run_dir: Path, done, environs: dict[int, str], budget: int):
    """What every default-path run must show, whatever the worker count."""
    assert done.returncode == 0, done.stderr[-3000:]
    run = load(run_dir)
    children = run.programs[~run.programs["mutation_kind"].isin(["founder", "migration", "reseed"])]
    assert len(children) == budget
    assert set(children["mutator"]) == {"llm"} and children["mutation_kind"].isin(["reflect", "crossover"]).all()
    evaluated = set(run.evaluations[run.evaluations["split"] == "search"]["program_id"])
    assert set(children["id"]) <= evaluated  # every child ran its search seeds (or its cascade)
    assert not (run.events["kind"] == "dropped").any()
    calls = run.calls
    assert len(calls) == budget and calls["program_id"].notna().all()
    assert (calls["input_tokens"] > 0).all() and (calls["output_tokens"] > 0).all()
    assert (calls["cost_usd"] > 0).all() and (calls["latency_s"] >= 3.0).all()
    assert (calls["model"] == "claude-sonnet-5-5").all()
    assert calls["cache_read_tokens"].sum() > 0  # the system prompt was cached
    assert not files_holding(run_dir, KEY)
    assert environs, "no worker or policy process was seen"
    holders = [environ.split("\n", 1)[0] for environ in environs.values() if KEY in environ]
    assert not holders
    assert "LLM: " in done.stderr and "per child" in done.stderr
    return run


def test_default_command_with_two_workers_makes_and_evaluates_every_child(api, tmp_path):
    out = tmp_path / "run"
    done, environs = search_command(
        "lift", "--mutator", "llm", "--budget", "4", *SHORT, "--out", str(out), base_url=api.url, cwd=tmp_path
    )
    run = check_llm_run(out, done, environs, budget=4)
    assert api.max_in_flight == 2  # two proposals in flight, each a 3 s call
    # The workers kept running episodes while calls were in flight.
    created = run.evaluations["created"].tolist()
    overlapping = [t for t in created if any(start < t < end for start, end in api.busy)]
    assert overlapping, "no episode finished while a call was in flight"
    busy = re.findall(r"workers (\d+)% busy", done.stderr)
    assert busy, done.stderr[-2000:]
    print(f"utilisation with 3 s API latency, two workers: {busy[-1]}%")


@pytest.mark.slow
def test_default_command_with_one_worker(api, tmp_path):
    out = tmp_path / "run"
    done, environs = search_command(
        "lift", "--mutator", "llm", "--budget", "2", "--workers", "1", *SHORT, "--out", str(out),
        base_url=api.url, cwd=tmp_path,
    )  # fmt: skip
    check_llm_run(out, done, environs, budget=2)
    assert api.max_in_flight == 1


@pytest.mark.slow
def test_the_exact_default_command(api, tmp_path):
    done, environs = search_command("lift", "--mutator", "llm", "--budget", "4", base_url=api.url, cwd=tmp_path)
    (out,) = (tmp_path / "results").iterdir()
    check_llm_run(out, done, environs, budget=4)


def test_no_key_is_one_line_exit_2_and_nothing_written(tmp_path):
    done, _ = search_command("lift", "--mutator", "llm", key=None, cwd=tmp_path, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "ANTHROPIC_API_KEY" in lines[0] and lines[0].startswith("error: ")
    assert not (tmp_path / "results").exists()


def test_a_run_failing_before_its_first_evaluation_leaves_no_run_directory(tmp_path):
    prompts = tmp_path / "prompts"
    prompts.mkdir()  # no templates in it: the mutator cannot be built
    done, _ = search_command(
        "lift", "--mutator", "llm", "--llm", "inbox", "--prompts-dir", str(prompts), *SHORT, "--out",
        str(tmp_path / "run"), cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and "missing prompt template" in done.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_proposals_failing_for_one_reason_stop_the_run_with_exit_1(tmp_path):
    server = MessagesServer().start()
    server.fallback = Scripted(fault="server_error", retry_after=0)
    try:
        done, _ = search_command(
            "lift", "--mutator", "llm", "--budget", "10", "--llm-backoff-s", "0.1", *SHORT, "--out",
            str(tmp_path / "run"), base_url=server.url, cwd=tmp_path,
        )  # fmt: skip
    finally:
        server.stop()
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: 3 proposals in a row failed (LLM call failed: InternalServerError)")
    run = load(tmp_path / "run")
    assert "failed" in set(run.events["kind"])
    # It stopped there: only the proposal already in flight beside the third was finished.
    assert 3 <= (run.events["kind"] == "dropped").sum() <= 4 and 3 <= len(run.calls) <= 4


@pytest.mark.slow
def test_calls_never_overshoot_their_limit_with_proposals_in_flight(api, tmp_path):
    api.latency_s = 0.5
    out = tmp_path / "run"
    done, _ = search_command(
        "lift", "--mutator", "llm", "--budget", "20", "--max-llm-calls", "5", *SHORT, "--out", str(out),
        base_url=api.url, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(load(out).calls) == 5 and "max-llm-calls 5 reached" in done.stderr, done.stderr[-3000:]


@pytest.mark.slow
def test_cost_never_overshoots_its_limit_with_proposals_in_flight(tmp_path):
    """Each call costs about $0.12 and may cost up to about $0.17 (16k tokens of output): with $0.50
    two proposals in flight each reserve a worst case and spend about $0.24 together; a third would
    find less than a worst case left for it, and the run stops below the limit. Spending until the
    total passed $0.50 would have made five calls and spent $0.61."""
    server = MessagesServer(latency_s=0.5).start()
    costly = {"input_tokens": 1000, "output_tokens": 12_000}
    server.responder = nudging_model(usage=costly | {"cache_creation_input_tokens": 0, "cache_read_input_tokens": 0})
    out = tmp_path / "run"
    try:
        done, _ = search_command(
            "lift", "--mutator", "llm", "--budget", "20", "--max-cost-usd", "0.5", *SHORT, "--out", str(out),
            base_url=server.url, cwd=tmp_path,
        )  # fmt: skip
    finally:
        server.stop()
    assert done.returncode == 0, done.stderr[-2000:]
    calls = load(out).calls
    assert 0 < calls["cost_usd"].sum() <= 0.5 and len(calls) >= 2
    assert "max-cost-usd 0.5 reached" in done.stderr


@pytest.mark.slow
def test_a_replay_that_no_longer_fits_stops_with_one_line(api, tmp_path):
    api.latency_s = 0.0
    source = tmp_path / "source"
    done, _ = search_command(
        "lift", "--mutator", "llm", "--budget", "2", "--islands", "1", *SHORT, "--out", str(source),
        base_url=api.url, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    done, _ = search_command(
        "lift", "--mutator", "llm", "--llm", f"replay:{source}", "--budget", "3", "--islands", "1", *SHORT,
        "--out", str(tmp_path / "replay"), cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: all 2 recorded replies are used")
    events = load(tmp_path / "replay").events
    error = events[events["kind"] == "mutator_error"].iloc[0]
    assert "ReplayExhausted" in error["detail"]["traceback"]
    assert "Traceback (most recent call last)" in (tmp_path / "replay" / "search.log").read_text()
