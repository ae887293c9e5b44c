"""Episode workers: the job a worker process runs, and the pools that run jobs and watch them.

Each worker process keeps one env per task (see `episode.simulation_for`), so a worker pays env
construction once. Pools run jobs on joblib's loky (default, local processes), a dask.distributed
cluster (local or across machines, see `dask_backend`), or `inline` (this process, in order; for
debugging). Jobs go in as soon as there is work, so the engine can keep workers busy while proposals
are being made.

The pool owns everything the engine needs to know about its workers: how long a job has been silent
(`silent_for`, from heartbeats the job sends every few steps: files on this machine for loky, Dask
events for Dask), how to kill and replace the workers of hung jobs (`restart`), and where a job's
key frames go (they come back as PNG bytes with the outcome and are written here, under the job's
`frames_dir`, before its future resolves).
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future, as_completed
from dataclasses import dataclass
from pathlib import Path

from evo_aor.runs.rundir import save_key_frames
from evo_aor.sandbox.client import PolicyFailure, PolicyLimits, probe_layers
from evo_aor.sandbox.layers import LAYERS
from evo_aor.secrets import is_secret_name, scrubbed_environ
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome

BACKENDS = ("loky", "dask", "inline")
HEARTBEAT_EVERY = 10  # steps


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
    frames_dir: str | None = None  # key frames are wanted, and go here (on the submitting machine)


def run_job(
    job: EpisodeJob,
    render_threads: int | None = None,
    memory_mb: int | None = None,
    beat: Callable[[], None] | None = None,
) -> EpisodeOutcome:
    """Runs in a worker: one episode, in an environment with no secrets, under a memory cap. `beat`
    is called at the start and every few steps; key frames come back as bytes in the outcome."""
    _prepare_worker(render_threads, memory_mb)
    if beat is not None:
        beat()
    on_step = None if beat is None else (lambda view: beat() if view.step % HEARTBEAT_EVERY == 0 else None)
    return run_episode(
        job.source, job.task, job.seed, job.config, keep_frames=job.frames_dir is not None, on_step=on_step
    )


def probe_sandbox(limits: PolicyLimits) -> dict[str, str]:
    """Runs in a worker: the jail report of a real policy process started there."""
    _prepare_worker(None, None)
    try:
        return probe_layers(limits)
    except PolicyFailure as failure:
        return dict.fromkeys(LAYERS, f"unknown: the policy process failed to start ({failure})")


def _prepare_worker(render_threads: int | None, memory_mb: int | None) -> None:
    for name in [n for n in os.environ if is_secret_name(n)]:
        del os.environ[name]
    if render_threads is not None:
        os.environ["LP_NUM_THREADS"] = str(render_threads)  # read when the GL context is made
    if memory_mb is not None:
        cap = memory_mb * 1024 * 1024
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft == resource.RLIM_INFINITY or soft > cap:
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))


@dataclass(frozen=True)
class FileBeat:
    """A job's heartbeat on a worker of this machine: the file's modification time."""

    path: str

    def __call__(self) -> None:
        Path(self.path).touch()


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
    """Submits episode jobs to a backend's workers; futures resolve to EpisodeOutcome (key frames
    written under the job's frames_dir)."""

    def __init__(self, backend: Backend = Backend()):
        self.backend = backend
        self._beats_dir = Path(tempfile.mkdtemp(prefix="evo-aor-beats-")) if backend.kind == "loky" else None
        self._beat_files: dict[Future, Path] = {}  # loky: each pending job's heartbeat file
        self._dask_futures: dict[Future, Future] = {}  # dask: each pending job's future there
        self._dask = None
        self._executor: Executor | None = None
        if backend.kind == "dask":
            from evo_aor.workers.dask_cluster import dask_episodes

            with scrubbed_environ():  # the cluster's workers are spawned now: they inherit no secrets
                self._dask = dask_episodes(backend.scheduler, backend.workers)
        else:
            self._executor = self._make_executor()

    def _make_executor(self, kill_workers: bool = False) -> Executor:
        if self.backend.kind == "inline":
            return InlineExecutor()
        from joblib.externals.loky import get_reusable_executor

        # loky spawns workers lazily and respawns dead ones from its own thread, always from
        # os.environ plus `env`: blanking every secret there keeps them out of every worker.
        blank = {name: "" for name in os.environ if is_secret_name(name)}
        # idle workers stay alive for an hour, so their envs survive slow proposals
        return get_reusable_executor(
            max_workers=self.backend.workers, timeout=3600, env=blank, kill_workers=kill_workers
        )

    def submit(self, job: EpisodeJob) -> Future:
        args = (job, self.backend.render_threads, self.backend.memory_mb)
        outer: Future = Future()
        if self._dask is not None:
            inner = self._dask.submit(run_job, *args)
            self._dask_futures[outer] = inner
        elif self.backend.kind == "loky":
            # A pool broken by a dead worker is replaced transparently by loky on the next call.
            self._executor = self._make_executor()
            beat = self._beats_dir / uuid.uuid4().hex
            self._beat_files[outer] = beat
            inner = self._executor.submit(run_job, *args, FileBeat(str(beat)))
        else:
            inner = self._executor.submit(run_job, *args)
        inner.add_done_callback(lambda done: self._settle(outer, done, job))
        return outer

    def _settle(self, outer: Future, done: Future, job: EpisodeJob) -> None:
        """Resolve `outer` once the outcome's key frames are written under job.frames_dir."""
        self._dask_futures.pop(outer, None)
        beat = self._beat_files.pop(outer, None)
        if beat is not None:
            beat.unlink(missing_ok=True)
        if outer.done():
            return
        try:
            outcome = done.result()
            if job.frames_dir is not None:
                save_key_frames(outcome, job.frames_dir)
        except BaseException as error:  # the worker died, the pool was restarted, a full disk
            outer.set_exception(error)
        else:
            outer.set_result(outcome)

    def silent_for(self, future: Future) -> float:
        """Seconds since the job behind `future` last showed life (0 until a worker has started it)."""
        if self._dask is not None:
            inner = self._dask_futures.get(future)
            return self._dask.silent_for(inner) if inner is not None else 0.0
        beat = self._beat_files.get(future)
        try:
            return max(0.0, time.time() - beat.stat().st_mtime) if beat is not None else 0.0
        except FileNotFoundError:  # not picked up by a worker yet
            return 0.0

    def restart(self, hung: Iterable[Future]) -> set[Future]:
        """Kill the workers running the `hung` jobs and start fresh ones; returns every other pending
        future that was lost with them (to be run again)."""
        hung = list(hung)
        if self._dask is not None:
            self._dask.restart([self._dask_futures.pop(f) for f in hung if f in self._dask_futures])
            return set()  # jobs on other workers go on; those lost with a restarted one fail as usual
        if self.backend.kind != "loky":
            return set()
        lost = {future for future in self._beat_files if not future.done()} - set(hung)
        self._executor.shutdown(wait=False, kill_workers=True)
        # loky then waits for the old workers before building new ones: they must be killed, not
        # waited for, or a hung one would hang this too.
        self._executor = self._make_executor(kill_workers=True)
        return lost

    def sandbox_reports(self, limits: PolicyLimits) -> dict[str, dict[str, str]]:
        """The jail report of a real policy process started where episodes run: {where: report},
        one per Dask worker, one for the loky workers (they share this machine)."""
        if self._dask is not None:
            return self._dask.on_every_worker(probe_sandbox, limits)
        if self.backend.kind == "inline":
            return {"this process": probe_sandbox(limits)}
        return {"the workers": self._make_executor().submit(probe_sandbox, limits).result(timeout=300)}

    def close(self) -> None:
        """Remove this pool's heartbeat files (workers stay up for the next pool)."""
        if self._beats_dir is not None:
            shutil.rmtree(self._beats_dir, ignore_errors=True)


def run_jobs(jobs: Iterable[EpisodeJob], backend: Backend = Backend()) -> Iterator[EpisodeOutcome]:
    """Outcomes in completion order."""
    pool = EpisodePool(backend)
    try:
        futures = [pool.submit(job) for job in jobs]
        for future in as_completed(futures):
            yield future.result()
    finally:
        pool.close()


def frames_path(frames_dir: str | Path | None) -> str | None:
    return str(Path(frames_dir).resolve()) if frames_dir else None
