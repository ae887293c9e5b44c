"""Shared fixtures."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from llm_server import MessagesServer

import evo_aor  # noqa: F401  (chooses MuJoCo's GL backend before a test module imports mujoco)

if TYPE_CHECKING:
    from evo_aor.evolution.summary import Summary


@pytest.fixture(autouse=True)
def no_held_secrets() -> Iterator[None]:
    """Secrets a test's backend took out of the environment stay in memory; not for the next test."""
    from evo_aor.secrets import forget_secrets

    yield
    forget_secrets()


@pytest.fixture
def messages_server(monkeypatch: pytest.MonkeyPatch) -> Iterator[MessagesServer]:
    """A loopback Messages API; ANTHROPIC_BASE_URL points the SDK at it, as a user would."""
    server = MessagesServer().start()
    monkeypatch.setenv("ANTHROPIC_BASE_URL", server.url)
    yield server
    server.stop()


@dataclass(frozen=True)
class MadeRun:
    """A real run made once for the analysis tests: its directory and the engine's Summary."""

    path: Path
    summary: Summary


@pytest.fixture(scope="session")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> MadeRun:
    """A short real Lift search with the tune mutator (2 islands, 4 candidates, held-out scored)."""
    from engine_support import small

    from evo_aor.search import run

    path = tmp_path_factory.mktemp("analysis") / "run"
    return MadeRun(path, run(small(seed=1), out=path, quiet=True))


@pytest.fixture(scope="session")
def failing_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real Lift run whose best still fails: its only seed program (blind) never grasps."""
    import shutil
    from dataclasses import replace

    from engine_support import ISLANDS_DIR, small

    from evo_aor.search import run

    root = tmp_path_factory.mktemp("failing")
    islands = root / "islands" / "lift"
    islands.mkdir(parents=True)
    shutil.copy(ISLANDS_DIR / "lift" / "blind.py", islands)
    config = small(
        islands=1, budget=1, search_seeds=2, selection_seeds=0, held_out_seeds=0, islands_dir=str(islands.parent)
    )
    run(replace(config, horizon=30), out=root / "run", quiet=True)
    return root / "run"


@dataclass(frozen=True)
class MadeAblation:
    """A real ablation (2 arms x 1 repeat, budget 2) made once: its directory, argv and printed table."""

    path: Path
    argv: list[str]
    stdout: str


@pytest.fixture(scope="session")
def tiny_ablation(tmp_path_factory: pytest.TempPathFactory) -> MadeAblation:
    from engine_support import ISLANDS_DIR

    from evo_aor.ablate import main
    from evo_aor.cli import run_cli

    path = tmp_path_factory.mktemp("ablation") / "ablation"
    argv = ["lift", "--arms", "single,islands", "--repeats", "1", "--budget", "2", "--mutator", "tune"]
    argv += ["--islands", "2", "--search-seeds", "2", "--cascade-seeds", "1", "--selection-seeds", "1"]
    argv += ["--held-out-seeds", "2", "--horizon", "90", "--islands-dir", str(ISLANDS_DIR), "--out", str(path)]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert run_cli(main, argv) == 0
    return MadeAblation(path, argv, stdout.getvalue())
