"""Worker processes: memory caps, and a worker that hangs or dies mid-search loses nothing, on loky
and on a Dask LocalCluster of worker processes (tests/test_dask_backend.py: a cluster started by
the `dask` commands)."""

from __future__ import annotations

import signal

import pytest
from fault_support import assert_dead_worker_handled, assert_hung_worker_handled, search_with_a_fault
from support import fixture_program

from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.workers.pool import Backend, EpisodeJob, run_jobs


def test_each_worker_runs_under_its_memory_cap():
    job = EpisodeJob(fixture_program("blind").source, "lift", 0, EpisodeConfig(horizon=2))
    (outcome,) = run_jobs([job], Backend(workers=2, memory_mb=6144))
    with open(f"/proc/{outcome.worker_pid}/limits") as limits:
        line = next(line for line in limits if line.startswith("Max address space"))
    assert line.split()[3] == str(6144 * 1024 * 1024)


@pytest.mark.slow
def test_a_hung_worker_is_killed_replaced_and_its_episode_fails_as_timeout(tmp_path):
    assert_hung_worker_handled(*search_with_a_fault(tmp_path / "run", signal.SIGSTOP))


@pytest.mark.slow
def test_a_worker_that_dies_is_replaced_and_its_episodes_run_again(tmp_path):
    summary, run, _ = search_with_a_fault(tmp_path / "run", signal.SIGKILL)
    assert_dead_worker_handled(summary, run)


DASK_LOCAL = Backend("dask", workers=2, scheduler="local")


@pytest.mark.slow
def test_on_a_dask_local_cluster_a_hung_worker_is_killed_and_replaced(tmp_path):
    """Heartbeats travel as Dask events: the engine never looks at a worker's disk."""
    from evo_aor.workers.dask_cluster import dask_episodes

    assert_hung_worker_handled(*search_with_a_fault(tmp_path / "run", signal.SIGSTOP, DASK_LOCAL))
    client = dask_episodes("local", 2).client
    client.wait_for_workers(2, timeout=60)  # the restarted worker is back
    assert len(client.scheduler_info()["workers"]) == 2


@pytest.mark.slow
def test_on_a_dask_local_cluster_a_dead_workers_episodes_run_again(tmp_path):
    """KilledWorker at once (no silent retries by the scheduler), then the engine's one re-run."""
    summary, run, _ = search_with_a_fault(tmp_path / "run", signal.SIGKILL, DASK_LOCAL)
    assert_dead_worker_handled(summary, run)
