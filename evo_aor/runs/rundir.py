"""A run's directory: `results/<run-id>/` with its database, config, programs, frames and log."""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

from evo_aor.config import ConfigError, SearchConfig, load_config_file, make_config
from evo_aor.runs.store import NotARunDatabase, RunDatabase, check_run_database

CONFIG_FILE = "config.toml"
DATABASE_FILE = "run.sqlite"
LOG_FILE = "search.log"
LOCK_FILE = "run.lock"


def program_file(run_path: Path, program_id: int) -> Path:
    """Where a run keeps a program's source."""
    return Path(run_path) / "programs" / f"{program_id:05d}.py"


def program_frames_dir(run_path: Path, program_id: int) -> Path:
    """Where a run keeps a program's key frames (one `seed<N>` folder per episode inside)."""
    return Path(run_path) / "frames" / f"{program_id:05d}"


def seed_frames_dir(frames_dir: Path, seed: int) -> Path:
    """The folder of one episode's key frames inside a program's frames folder."""
    return Path(frames_dir) / f"seed{seed}"


def key_frame_file_name(step: int, why: str, phase: str, camera: str) -> str:
    """The PNG name of one key frame; `parse_key_frame_file_name` reads it back."""
    slug = "".join(c if c.isalnum() else "-" for c in phase)[:24] or "phase"
    return f"{step:04d}_{why}_{slug}_{camera}.png"


def save_key_frames(outcome, frames_dir: str | Path) -> None:
    """Write the key frames an episode brought back as PNG bytes under `frames_dir` (one `seed<N>`
    folder), point its key-frame records at the files, and drop the bytes."""
    for relative, data in outcome.frame_png.items():
        path = Path(frames_dir) / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    for frame in outcome.key_frames:
        frame["files"] = {camera: str(Path(frames_dir) / name) for camera, name in frame["files"].items()}
    outcome.frame_png = {}


def parse_key_frame_file_name(name: str) -> tuple[int, str, str, str]:
    """(step, why, phase slug, camera) from a name made by `key_frame_file_name`."""
    stem, camera = Path(name).stem.rsplit("_", 1)
    step, why, phase = stem.split("_", 2)
    return int(step), why, phase, camera


@dataclass
class RunDirectory:
    path: Path
    config: SearchConfig
    db: RunDatabase

    @property
    def log_path(self) -> Path:
        return self.path / LOG_FILE

    def program_path(self, program_id: int) -> Path:
        return program_file(self.path, program_id)

    def update_config(self, **changes) -> None:
        """Change settings of where the run executes (a resume's), in memory and in its config file."""
        self.config = replace(self.config, **changes)
        (self.path / CONFIG_FILE).write_text(self.config.to_toml())

    def close(self) -> None:
        self.db.close()
        (self.path / LOCK_FILE).unlink(missing_ok=True)


def new_run_id(config: SearchConfig) -> str:
    arm = config.arm if config.arm != "islands" else f"islands{config.islands}"
    return f"{config.task}-{config.mutator}-{arm}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid() % 1000:03d}"


def create_run(
    config: SearchConfig, out: str | Path | None = None, results_root: str | Path = "results"
) -> RunDirectory:
    """A fresh run directory; refuses one that already holds a run."""
    path = Path(out) if out else Path(results_root) / new_run_id(config)
    if (path / DATABASE_FILE).exists():
        raise ConfigError(f"{path} already holds a run; use --resume {path} to continue it")
    path.mkdir(parents=True, exist_ok=True)
    (path / "programs").mkdir(exist_ok=True)
    _lock(path)
    (path / CONFIG_FILE).write_text(config.to_toml())
    return RunDirectory(path, config, RunDatabase(path / DATABASE_FILE))


def discard_run(path: Path, keep_folder: bool) -> None:
    """Remove a run that never evaluated anything: its folder, or only what the run wrote into a
    folder that was there before it."""
    if not keep_folder:
        shutil.rmtree(path, ignore_errors=True)
        return
    for name in (CONFIG_FILE, DATABASE_FILE, f"{DATABASE_FILE}-wal", f"{DATABASE_FILE}-shm", LOG_FILE, LOCK_FILE):
        (path / name).unlink(missing_ok=True)
    for name in ("programs", "inbox", "frames", "sheets"):
        shutil.rmtree(path / name, ignore_errors=True)


def open_run(path: str | Path, expected: SearchConfig | None = None) -> RunDirectory:
    """An existing run, for resuming; its own config wins, and a different one is an error."""
    path = Path(path)
    if not path.is_dir():
        raise ConfigError(f"no such run directory: {path}")
    if not (path / CONFIG_FILE).is_file() or not (path / DATABASE_FILE).is_file():
        raise ConfigError(f"{path} is not an evo-aor run (no {CONFIG_FILE} or {DATABASE_FILE})")
    config = make_config(**load_config_file(path / CONFIG_FILE))
    check_database(path / DATABASE_FILE)
    differing = expected.differences(config) if expected is not None else []
    if differing:
        raise ConfigError(f"{path} was run with a different config ({', '.join(differing)} differ)")
    _lock(path)
    return RunDirectory(path, config, RunDatabase(path / DATABASE_FILE))


def check_database(path: Path) -> None:
    """Refuse a file that is not an evo-aor run database, before anything writes to it."""
    try:
        check_run_database(path)
    except NotARunDatabase as error:
        raise ConfigError(str(error)) from None


def _lock(path: Path) -> None:
    """One search process per run directory; a lock left by a killed process is taken over."""
    lock = path / LOCK_FILE
    if lock.exists():
        try:
            pid = int(lock.read_text().strip() or 0)
        except ValueError:
            pid = 0
        if pid and pid != os.getpid() and _alive(pid):
            raise ConfigError(f"{path} is in use by process {pid}")
    lock.write_text(str(os.getpid()))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
