"""Episodes on the pool's workers: submitted, collected, run again once when their worker is lost,
and failed as timeouts when the watchdog finds them silent."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path

from evo_aor.runs.rundir import program_frames_dir
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.vocab import Event, FailureMode, Split
from evo_aor.workers.pool import EpisodeJob, EpisodePool


@dataclass(frozen=True)
class RunningEpisode:
    program_id: int
    split: str  # Split (EVIDENCE for a proposal's re-run with key frames)
    seed: int
    submitted: float
    attempt: int  # 1 once its first worker was lost


class EpisodeScheduler:
    """The run's episodes in flight. `collect` turns a finished future into (episode, outcome), or
    None when the episode was lost with its worker and went back to the pool."""

    def __init__(
        self,
        pool: EpisodePool,
        task: str,
        config: EpisodeConfig,
        run_path: Path,
        source_of: Callable[[int], str],
        add_event: Callable[..., None],
        watchdog_s: float,
    ):
        self.pool, self.task, self.config, self.run_path = pool, task, config, run_path
        self.source_of, self.add_event, self.watchdog_s = source_of, add_event, watchdog_s
        self.running: dict[Future, RunningEpisode] = {}
        self.busy_s = 0.0  # worker time spent in the episodes collected this session
        self.weaker_sandbox: dict[str, str] = {}  # accepted missing layers, as the episodes reported them

    def submit(self, program_id: int, split: str, seed: int, attempt: int = 0) -> None:
        config, frames = self.config, None
        if split == Split.EVIDENCE:  # key frames and the per-step trace, for the mutator's prompt
            config = replace(config, record_trace=True)
            frames = str(program_frames_dir(self.run_path, program_id))  # the pool writes them here
        job = EpisodeJob(self.source_of(program_id), self.task, seed, config, frames)
        self.running[self.pool.submit(job)] = RunningEpisode(program_id, split, seed, time.monotonic(), attempt)

    def counted(self) -> int:
        """Episodes running that count against the episode budget (all but held-out ones)."""
        return sum(1 for r in self.running.values() if r.split != Split.HELD_OUT)

    def collect(self, future: Future) -> tuple[RunningEpisode, EpisodeOutcome] | None:
        episode = self.running.pop(future)
        try:
            outcome: EpisodeOutcome = future.result()
        except Exception as error:  # the worker died (or the pool was restarted under it)
            reason = " ".join(str(error).split())[:200] or type(error).__name__
            self.add_event(
                Event.WORKER_LOST,
                f"episode of program {episode.program_id} seed {episode.seed} lost "
                f"with its worker ({reason}); " + ("running it again" if episode.attempt == 0 else "a crash outcome"),
                program_id=episode.program_id,
            )
            if episode.attempt == 0:
                self.submit(episode.program_id, episode.split, episode.seed, attempt=1)
                return None
            outcome = lost_episode(self.task, episode.seed, f"worker died twice: {reason}", FailureMode.CRASH)
        self.busy_s += outcome.wall_s
        self.weaker_sandbox.update(outcome.weaker_sandbox)
        return episode, outcome

    def watchdog(self) -> None:
        """A job the pool has heard nothing from for `watchdog_s` is hung: its worker is killed and
        replaced, that episode fails as `timeout`, and every other episode lost with it runs again."""
        overdue = [future for future in self.running if self.pool.silent_for(future) > self.watchdog_s]
        if not overdue:
            return
        limit = self.watchdog_s
        self.add_event(Event.WATCHDOG, f"{len(overdue)} episode(s) silent for over {limit:.0f} s; restarting workers")
        for future in self.pool.restart(overdue):
            episode = self.running.pop(future, None)  # killed with the hung one: run again, nothing lost
            if episode is not None:
                self.submit(episode.program_id, episode.split, episode.seed, episode.attempt)
        for future in overdue:
            episode = self.running.pop(future)
            failed: Future = Future()
            failed.set_result(lost_episode(self.task, episode.seed, "worker hung; killed", FailureMode.TIMEOUT))
            self.running[failed] = episode


def lost_episode(task: str, seed: int, reason: str, mode: str) -> EpisodeOutcome:
    return EpisodeOutcome(task=task, seed=seed, program_hash="", failure=reason, failure_mode=mode)
