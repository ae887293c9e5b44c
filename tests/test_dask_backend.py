"""The Dask backend: the same episodes as loky, key frames that come back with the result, and a
search on a cluster started with the `dask scheduler` and `dask worker` commands whose workers cannot
see the run directory (a private mount over it), as on another machine."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from engine_support import llm_config
from fault_support import assert_hung_worker_handled, search_with_a_fault
from llm_server import MessagesServer, Scripted
from support import fixture_program

from evo_aor.mutators.llm.evidence import TILE
from evo_aor.sandbox.client import PACKAGE_PARENT
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.workers.dask_cluster import close_client
from evo_aor.workers.pool import Backend, EpisodeJob, run_job, run_jobs


def test_dask_local_cluster_gives_the_same_outcomes_as_loky():
    program = fixture_program("grasp")
    config = EpisodeConfig(horizon=50)
    jobs = [EpisodeJob(program.source, "lift", seed, config) for seed in (21, 22)]
    by_loky = {o.seed: o for o in run_jobs(jobs, Backend("loky", workers=2))}
    by_dask = {o.seed: o for o in run_jobs(jobs, Backend("dask", workers=2, scheduler="local"))}
    assert set(by_dask) == {21, 22}
    for seed in (21, 22):
        assert by_dask[seed].trace == by_loky[seed].trace
        assert by_dask[seed].phase_log == by_loky[seed].phase_log
    assert {o.worker_pid for o in by_dask.values()}.isdisjoint({o.worker_pid for o in by_loky.values()})


def test_a_job_brings_its_key_frames_back_and_the_pool_writes_them_where_they_were_asked_for(tmp_path):
    job = EpisodeJob(fixture_program("grasp").source, "lift", 3, EpisodeConfig(horizon=30), str(tmp_path / "frames"))
    outcome = run_job(job)  # what a worker does: nothing on its own disk
    assert not (tmp_path / "frames").exists()
    assert outcome.frame_png and all(data.startswith(b"\x89PNG") for data in outcome.frame_png.values())
    assert "frame_png" not in outcome.to_dict()
    (pooled,) = run_jobs([job], Backend("dask", workers=2, scheduler="local"))
    assert pooled.frame_png == {}
    files = [path for frame in pooled.key_frames for path in frame["files"].values()]
    assert len(files) == len(outcome.frame_png) and all(Path(path).is_file() for path in files)
    assert all(path.startswith(str(tmp_path / "frames" / "seed3")) for path in files)


def _wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


@pytest.fixture
def dask_commands_cluster(tmp_path):
    """A scheduler and two workers started by `python -m dask scheduler|worker` on loopback; the
    workers run in their own mount namespace with an empty tmpfs over `tmp_path/engine`, so they
    cannot see what the search writes there. Yields (scheduler address, that folder)."""
    hidden = tmp_path / "engine"
    hidden.mkdir()
    scheduler_file = tmp_path / "scheduler.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANTHROPIC_")}
    env |= {"PYTHONPATH": PACKAGE_PARENT, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
    started = []
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
         "--scheduler-file", str(scheduler_file)],
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    started.append(scheduler)
    address = None
    try:
        address = _wait_for(
            lambda: scheduler_file.is_file() and json.loads(scheduler_file.read_text() or "{}").get("address"),
            60,
            "the scheduler's address",
        )
        script = 'mount -t tmpfs evo-aor-elsewhere "$1" && shift && exec "$@"'
        worker_command = [sys.executable, "-m", "dask", "worker", address, "--nworkers", "2", "--nthreads", "1",
                          "--no-dashboard", "--host", "127.0.0.1"]  # fmt: skip
        workers = subprocess.Popen(
            ["unshare", "--mount", "--propagation", "private", "sh", "-c", script, "sh", str(hidden), *worker_command],
            env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        started.append(workers)
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        yield address, hidden
    finally:
        if address:
            close_client(address)  # before the cluster goes: a client left behind retries to connect
        for process in reversed(started):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=60)


def _sheet_tiles(image_block: dict) -> list[np.ndarray]:
    """The agentview and side tiles of every column of a contact sheet sent to the model."""
    png = np.frombuffer(base64.b64decode(image_block["source"]["data"]), np.uint8)
    sheet = cv2.imdecode(png, cv2.IMREAD_COLOR)
    columns = sheet.shape[1] // TILE
    return [sheet[row * TILE : (row + 1) * TILE, c * TILE : (c + 1) * TILE] for c in range(columns) for row in (0, 1)]


@pytest.mark.slow
def test_a_search_on_a_cluster_of_dask_commands_gets_its_key_frames_and_contact_sheets(dask_commands_cluster):
    """The llm mutator's evidence episodes run on workers that cannot see the run directory: their
    key frames come back with the results, so the contact sheets shown to the model are not blank."""
    from evo_aor.search import run

    address, hidden = dask_commands_cluster
    server = MessagesServer().start()
    edit = {"search": '"down_steps": (8, 1, 50)', "replace": '"down_steps": (9, 1, 50)'}
    answer = {"diagnosis": ["x"], "reasoning": "r", "strategy": "s", "confidence": 0.5, "edits": [edit]}
    server.fallback = Scripted(answer)
    patch = pytest.MonkeyPatch()
    patch.setenv("ANTHROPIC_BASE_URL", server.url)
    patch.setenv("ANTHROPIC_API_KEY", "sk-ant-test-not-a-secret")
    try:
        config = llm_config(hidden, budget=1, backend="dask", scheduler=address, workers=2)
        summary = run(config, out=hidden / "run", quiet=True)
    finally:
        patch.undo()
        server.stop()
    assert summary.failed is None and summary.candidates == 1
    images = [b for b in server.requests[0].body["messages"][0]["content"] if b["type"] == "image"]
    assert len(images) == 2
    for image in images:
        for tile in _sheet_tiles(image):  # a missing frame is a black tile (with the markers drawn on it)
            assert (tile.max(axis=2) < 16).mean() < 0.5, "a blank tile: a key frame did not come back"
    frames = list((hidden / "run" / "frames").rglob("*.png"))
    assert len(frames) >= 4


@pytest.mark.slow
def test_on_a_cluster_of_dask_commands_a_hung_worker_is_killed_and_replaced(dask_commands_cluster):
    address, hidden = dask_commands_cluster
    backend = Backend("dask", workers=2, scheduler=address)
    assert_hung_worker_handled(*search_with_a_fault(hidden / "run", signal.SIGSTOP, backend))
