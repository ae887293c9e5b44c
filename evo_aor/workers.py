"""Episode workers: the job a worker process runs, and the pools that run jobs.

Each worker process keeps one env per task (see `episode.simulation_for`), so a worker pays env
construction once. Pools are `concurrent.futures` executors: joblib's loky (default, local
processes), a dask.distributed cluster (`Client.get_executor`), or `inline` (this process, in order;
for debugging). Jobs go in as soon as there is work, so the engine can keep workers busy while
proposals are being made.
"""

from __future__ import annotations

import os
import resource
from collections.abc import Iterable, Iterator
from concurrent.futures import Executor, Future, as_completed
from dataclasses import dataclass
from pathlib import Path

from evo_aor.episode import EpisodeConfig, run_episode
from evo_aor.outcome import EpisodeOutcome
from evo_aor.sandbox.client import PolicyFailure, PolicyLimits, probe_layers
from evo_aor.sandbox.layers import LAYERS
from evo_aor.secrets import is_secret_name, scrubbed_environ

BACKENDS = ("loky", "dask", "inline")


@dataclass(frozen=True)
class Backend:
    """Where episodes run: pool kind, worker count, and a Dask scheduler if any."""

    kind: str = "loky"
    workers: int = 2
    scheduler: str | None = None  # "local" for a LocalCluster on loopback, or a scheduler address
    render_threads: int | None = None  # LP_NUM_THREADS for llvmpipe in each worker (None: Mesa's default)
    memory_mb: int = 8192  # address-space cap of each worker (a Stack worker maps about 3.3 GB)

    def __post_init__(self) -> None:
        if self.kind not in BACKENDS:
            raise ValueError(f"unknown backend {self.kind!r} (known: {', '.join(BACKENDS)})")
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers}")
        if self.kind == "dask" and not self.scheduler:
            raise ValueError("the dask backend needs a scheduler: an address or 'local'")


@dataclass(frozen=True)
class EpisodeJob:
    source: str
    task: str
    seed: int
    config: EpisodeConfig
    frames_dir: str | None = None
    heartbeat: str | None = None  # a file the worker touches while it runs this job (for the watchdog)


def run_job(job: EpisodeJob, render_threads: int | None = None, memory_mb: int | None = None) -> EpisodeOutcome:
    """Runs in a worker: one episode, in an environment with no secrets, under a memory cap."""
    for name in [n for n in os.environ if is_secret_name(n)]:
        del os.environ[name]
    if render_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(render_threads)  # read when the GL context is made
    if memory_mb is not None:
        cap = memory_mb * 1024 * 1024
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft == resource.RLIM_INFINITY or soft > cap:
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    beat = _heartbeat(job.heartbeat)
    return run_episode(job.source, job.task, job.seed, job.config, job.frames_dir, on_step=beat)


def probe_sandbox(limits: PolicyLimits) -> dict[str, str]:
    """Runs in a worker: the jail report of a real policy process started there."""
    for name in [n for n in os.environ if is_secret_name(n)]:
        del os.environ[name]
    try:
        return probe_layers(limits)
    except PolicyFailure as failure:
        return dict.fromkeys(LAYERS, f"unknown: the policy process failed to start ({failure})")


HEARTBEAT_EVERY = 10  # steps


def _heartbeat(path: str | None):
    """Touch `path` now and every few steps: a file that stops changing means a hung worker."""
    if path is None:
        return None
    beat = Path(path)
    beat.parent.mkdir(parents=True, exist_ok=True)
    beat.write_text(str(os.getpid()))

    def on_step(view) -> None:
        if view.step % HEARTBEAT_EVERY == 0:
            os.utime(beat)

    return on_step


class InlineExecutor(Executor):
    """Runs each job at submit time in this process; for debugging and single-process use."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as error:
            future.set_exception(error)
        return future


class EpisodePool:
    """Submits episode jobs to a backend's workers; futures resolve to EpisodeOutcome."""

    def __init__(self, backend: Backend = Backend()):
        self.backend = backend
        self._executor = self._make_executor()

    def _make_executor(self, kill_workers: bool = False) -> Executor:
        if self.backend.kind == "inline":
            return InlineExecutor()
        if self.backend.kind == "dask":
            from evo_aor.dask_backend import dask_client

            with scrubbed_environ():  # the cluster's workers are spawned now: they inherit no secrets
                return dask_client(self.backend.scheduler, self.backend.workers).get_executor(pure=False)
        from joblib.externals.loky import get_reusable_executor

        # loky spawns workers lazily and respawns dead ones from its own thread, always from
        # os.environ plus `env`: blanking every secret there keeps them out of every worker.
        blank = {name: "" for name in os.environ if is_secret_name(name)}
        # idle workers stay alive for an hour, so their envs survive slow proposals
        return get_reusable_executor(
            max_workers=self.backend.workers, timeout=3600, env=blank, kill_workers=kill_workers
        )

    def submit(self, job: EpisodeJob) -> Future:
        if self.backend.kind == "loky":
            # A pool broken by a dead worker is replaced transparently by loky on the next call.
            self._executor = self._make_executor()
        return self._executor.submit(run_job, job, self.backend.render_threads, self.backend.memory_mb)

    def restart(self) -> None:
        """Kill every worker (e.g. one that hangs) and start fresh ones; pending futures fail."""
        if self.backend.kind == "loky":
            self._executor.shutdown(wait=False, kill_workers=True)
        # loky then waits for the old workers before building new ones: they must be killed, not
        # waited for, or a hung one would hang this too.
        self._executor = self._make_executor(kill_workers=True)

    def sandbox_reports(self, limits: PolicyLimits) -> dict[str, dict[str, str]]:
        """The jail report of a real policy process started where episodes run: {where: report}."""
        if self.backend.kind == "inline":
            return {"this process": probe_sandbox(limits)}
        return {"the workers": self._executor.submit(probe_sandbox, limits).result(timeout=300)}

    def close(self) -> None:
        """Nothing to release (workers stay up for the next pool)."""


def run_jobs(jobs: Iterable[EpisodeJob], backend: Backend = Backend()) -> Iterator[EpisodeOutcome]:
    """Outcomes in completion order."""
    pool = EpisodePool(backend)
    futures = [pool.submit(job) for job in jobs]
    for future in as_completed(futures):
        yield future.result()


def frames_path(frames_dir: str | Path | None) -> str | None:
    return str(Path(frames_dir).resolve()) if frames_dir else None
