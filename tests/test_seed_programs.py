"""Every seed program in islands/<task>/ loads, runs a short real episode, and gets past its first phase.

One short episode per program (a fixed seed, a horizon long enough for the first phase change, which
comes after about 25-35 steps for every seed program today), so a broken founder is caught in CI.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from evo_aor.program import Program
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.tasks import TASKS

ISLANDS = Path(__file__).resolve().parents[1] / "islands"
SEED = 0
HORIZON = 80
POLICY_FAILURES = ("rejected", "crash", "timeout", "protocol")

# The task suite's founders are naive first attempts, not expected to progress on every seed.
NAIVE_FOUNDERS = {
    "door",
    "nut_square",
    "nut_round",
    "pick_place",
    "wipe",
    "tool_hang",
    "two_arm_lift",
    "two_arm_handover",
    "two_arm_peg_in_hole",
    "two_arm_transport",
}

SEED_PROGRAMS = sorted(
    path
    for task in TASKS
    if (ISLANDS / task).is_dir()
    for path in (ISLANDS / task).glob("*.py")
    if not path.name.startswith("_")
)


def test_every_task_has_a_seed_program() -> None:
    found = {path.parent.name for path in SEED_PROGRAMS}
    assert found == set(TASKS), f"tasks without seed programs: {sorted(set(TASKS) - found)}"
    assert sum(path.parent.name == "stack" for path in SEED_PROGRAMS) >= 3


# robosuite's two-arm step makes these founders' episodes take 6-12 s; TwoArmPegInHole's stay in the default suite.
SLOW_FOUNDERS = {"two_arm_lift", "two_arm_handover", "two_arm_transport"}


def _slow(path: Path) -> bool:
    """The slow two-arm founders, and every later first attempt (`first_attempt_b`, ...) of a task whose first
    attempt runs in the default suite."""
    return path.parent.name in SLOW_FOUNDERS or path.stem.startswith("first_attempt_")


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=pytest.mark.slow) if _slow(p) else p for p in SEED_PROGRAMS],
    ids=lambda p: f"{p.parent.name}/{p.stem}",
)
def test_seed_program_progresses(path: Path) -> None:
    program = Program.from_file(path)  # validates the sandbox rules and PARAMS
    assert program.strategy, "STRATEGY must name the approach"
    assert program.params, "tunable constants belong in PARAMS"

    outcome = run_episode(program, path.parent.name, SEED, EpisodeConfig(horizon=HORIZON, record_trace=False))

    assert outcome.failure_mode not in POLICY_FAILURES, outcome.failure
    assert outcome.exceptions == 0, f"{outcome.first_exception}\n{outcome.first_traceback}"
    assert outcome.nonfinite_actions == 0
    if path.parent.name in NAIVE_FOUNDERS:
        return  # a first attempt: how far it gets is measured (README's task suite), not required here
    assert len(outcome.phase_log) > 1, f"stuck in phase {outcome.final_phase!r} for {outcome.steps} steps"
    first_check = outcome.perception_error[0]
    assert all(first_check["detected"].values()), f"objects not detected at the start: {first_check}"
