"""Faults sent to real workers in the middle of a real search, and what must hold afterwards."""

from __future__ import annotations

import os
import sqlite3
import threading
import time

import psutil
from engine_support import ScriptedMutator, grasp_variant, run_engine, small

POLICY_HOST = "evo_aor.sandbox.host"


def busy_worker(deadline: float) -> psutil.Process:
    """A worker process of this test (loky, Dask, local or started by a command) that is running an
    episode now: the parent of a policy process."""
    while time.monotonic() < deadline:
        for process in psutil.Process().children(recursive=True):
            try:
                if POLICY_HOST in " ".join(process.cmdline()):
                    return process.parent()
            except psutil.Error:  # an episode that just ended
                continue
        time.sleep(0.05)
    raise AssertionError("no worker ran an episode within the deadline")


def evaluations(out) -> int:
    try:
        with sqlite3.connect(out / "run.sqlite", timeout=5) as db:
            return db.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
    except sqlite3.OperationalError:
        return 0


def search_with_a_fault(out, fault, backend=None):
    """Run a small search (into `out`) in a thread; once episodes are flowing, `fault` is sent to a
    worker that is running one. Returns (summary, run tables, the victim's pid)."""
    counter = iter(range(16, 40))
    mutator = ScriptedMutator(lambda context: grasp_variant(next(counter)))
    config = small(islands=1, budget=3, held_out_seeds=0, search_seeds=3, cascade_seeds=3, watchdog_s=12.0)
    result = {}

    def search():
        try:
            result["summary"], result["run"] = run_engine(config, mutator, out, backend=backend)
        except BaseException as error:  # handed to the test thread, which fails with it
            result["error"] = error

    thread = threading.Thread(target=search, daemon=True)
    thread.start()
    deadline = time.monotonic() + 180
    while evaluations(out) < 2 and time.monotonic() < deadline and thread.is_alive():
        time.sleep(0.3)
    assert evaluations(out) >= 2, result.get("error")
    victim = busy_worker(time.monotonic() + 60)
    os.kill(victim.pid, fault)
    thread.join(timeout=400)
    assert not thread.is_alive(), "the search did not finish"
    if "error" in result:
        raise result["error"]
    return result["summary"], result["run"], victim.pid


def assert_nothing_lost(summary, run):
    assert summary.candidates == 3 and summary.stop_reason.startswith("budget")
    keys = list(zip(run.evaluations["program_id"], run.evaluations["split"], run.evaluations["seed"], strict=True))
    assert len(keys) == len(set(keys))
    for _, program in run.programs.iterrows():
        assert program["status"] != "evaluating", program["id"]


def assert_hung_worker_handled(summary, run, victim: int):
    assert "watchdog" in set(run.events["kind"])
    hung = run.evaluations[run.evaluations["failure"] == "worker hung; killed"]
    assert len(hung) == 1 and hung.iloc[0]["failure_mode"] == "timeout"
    assert not psutil.pid_exists(victim) or psutil.Process(victim).status() == psutil.STATUS_ZOMBIE  # killed
    assert_nothing_lost(summary, run)


def assert_dead_worker_handled(summary, run):
    assert "worker_lost" in set(run.events["kind"])
    assert (run.evaluations["failure_mode"] == "crash").sum() == 0  # re-run, not lost
    assert_nothing_lost(summary, run)
