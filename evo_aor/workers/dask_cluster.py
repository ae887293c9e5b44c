"""Episodes on a dask.distributed cluster, with liveness that travels through Dask.

`scheduler="local"` starts a LocalCluster of worker processes on loopback, kept for the life of this
process so workers keep their envs between evaluations; any other value is a scheduler address
(workers on other machines). Nothing here reads the workers' disks:
- a job beats by logging an event on `HEARTBEAT_TOPIC` from its worker; the scheduler forwards it
  to this client, which notes when (on this machine's clock) and on which worker each job last beat;
- a hung job's worker is restarted through its nanny (the nanny kills the process and starts a new
  one), after the job is cancelled so that the scheduler does not hand it to another worker;
- results, key frames included (PNG bytes in the outcome), come back as the task's result.
A worker that dies fails its job with `KilledWorker` at once (the LocalCluster's scheduler allows no
silent retries; give a remote one `DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=0`), so the engine
decides what runs again.
"""

from __future__ import annotations

import atexit
import os
import threading
import time
import uuid
from concurrent.futures import Future
from dataclasses import dataclass

HEARTBEAT_TOPIC = "evo-aor-heartbeat"
WORKER_WAIT_S = 120.0  # for a remote cluster's first worker to connect
RESTART_TIMEOUT_S = 60.0  # for a restarted worker to be killed and come back
BEAT_INTERVAL_S = 1.0  # at most one beat a second per job: the scheduler keeps the events

_EPISODES: dict[tuple[str, int], DaskEpisodes] = {}


@dataclass(frozen=True)
class DaskBeat:
    """A job's heartbeat on a Dask worker: an event the scheduler forwards to the submitting client."""

    key: str

    def __call__(self) -> None:
        from distributed import get_worker

        now = time.monotonic()
        last = _LAST_BEAT.get(self.key)
        if last is not None and now - last < BEAT_INTERVAL_S:
            return
        _LAST_BEAT[self.key] = now
        worker = get_worker()
        worker.log_event(HEARTBEAT_TOPIC, {"key": self.key, "worker": worker.address, "pid": os.getpid()})


_LAST_BEAT: dict[str, float] = {}  # in the worker: when each of its jobs last sent a beat


class DaskEpisodes:
    """Submits jobs to a cluster and keeps, per job, when and on which worker it last beat."""

    def __init__(self, client):
        self.client = client
        self._lock = threading.Lock()
        self._beats: dict[str, tuple[float, str]] = {}  # key -> (monotonic time here, worker address)
        self._tasks: dict[Future, object] = {}  # our future -> the distributed future behind it
        client.subscribe_topic(HEARTBEAT_TOPIC, self._on_beat)

    def _on_beat(self, event) -> None:
        _, message = event
        with self._lock:
            self._beats[message["key"]] = (time.monotonic(), message["worker"])

    def submit(self, fn, *args) -> Future:
        """`fn(*args, beat)` on some worker, `beat` a DaskBeat of this job; a concurrent future."""
        key = f"evo-aor-episode-{uuid.uuid4().hex}"
        task = self.client.submit(fn, *args, DaskBeat(key), key=key, pure=False)
        future: Future = Future()
        self._tasks[future] = task
        task.add_done_callback(lambda done: self._settle(future, done))
        return future

    def _settle(self, future: Future, task) -> None:
        """Hand a finished distributed future's result (or error) to our concurrent future."""
        self._tasks.pop(future, None)
        with self._lock:
            self._beats.pop(task.key, None)
        if future.done():
            return
        try:
            future.set_result(task.result(timeout=60))
        except BaseException as error:  # KilledWorker, a cancelled task, the job's own exception
            future.set_exception(error)

    def silent_for(self, future: Future) -> float:
        """Seconds since the job behind `future` last beat; 0 until it has started on a worker."""
        task = self._tasks.get(future)
        with self._lock:
            beat = self._beats.get(task.key) if task is not None else None
        return 0.0 if beat is None else time.monotonic() - beat[0]

    def restart(self, hung: list[Future]) -> None:
        """Cancel the hung jobs and restart the workers they ran on (their nannies kill and replace
        the processes). Jobs on other workers go on; any other job lost with a restarted worker
        fails with KilledWorker and comes back to the engine like any lost job."""
        workers = set()
        for future in hung:
            task = self._tasks.pop(future, None)
            if task is None:
                continue
            with self._lock:
                beat = self._beats.pop(task.key, None)
            if beat is not None:
                workers.add(beat[1])
            task.cancel()
        if workers:
            self.client.restart_workers(sorted(workers), timeout=RESTART_TIMEOUT_S, raise_for_error=False)

    def on_every_worker(self, fn, *args, timeout_s: float = 300.0) -> dict[str, object]:
        """`fn(*args)` once on each connected worker, as a task pinned to it: {worker address: result}."""
        self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        workers = sorted(self.client.scheduler_info()["workers"])
        tasks = {
            address: self.client.submit(fn, *args, workers=[address], allow_other_workers=False, pure=False)
            for address in workers
        }
        return {address: task.result(timeout=timeout_s) for address, task in tasks.items()}


def dask_episodes(scheduler: str, workers: int) -> DaskEpisodes:
    """The (cached) DaskEpisodes of a distributed Client for `scheduler`."""
    key = (scheduler, workers)
    if key not in _EPISODES:
        _EPISODES[key] = DaskEpisodes(_client(scheduler, workers))
    return _EPISODES[key]


def close_client(scheduler: str) -> None:
    """Close the cached clients of `scheduler` (before its cluster goes away)."""
    for key in [key for key in _EPISODES if key[0] == scheduler]:
        _EPISODES.pop(key).client.close()


def _client(scheduler: str, workers: int):
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler != "local":
        client = Client(scheduler)
        atexit.register(client.close)
        return client
    # No silent retries of a job whose worker died: the engine runs it again, once.
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        )
    client = Client(cluster)
    atexit.register(cluster.close)
    atexit.register(client.close)
    return client
