"""Failure categories and prompt evidence from outcome records, for tasks with and without things to carry."""

from __future__ import annotations

import pytest

from evo_aor.mutators.llm.evidence import PRESETS, episode_summary, seed_table
from evo_aor.mutators.llm.systematic import initial_state_hint
from evo_aor.sim.diagnostics import classify_failure
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import get_task

FULL = PRESETS["full"]


def outcome(task: str, seed: int = 0, reach: float = 0.2, contacts: dict | None = None, **diagnostics):
    """A recorded outcome with these diagnostics (the rest as an episode that touched and held nothing)."""
    recorded = {
        "finger_contact_steps": contacts or {},
        "first_finger_contact": dict.fromkeys(contacts or {}, 3),
        "grasp_steps": 0,
        "grasp_steps_by_object": {},
        "first_grasp_step": None,
        "grasp_losses": 0,
        "max_lift_m": 0.0,
        "watched_displacement_m": {},
        "final_grasped": False,
    }
    return EpisodeOutcome(
        task=task, seed=seed, program_hash="", steps=100, min_eef_target_dist=reach, diagnostics=recorded | diagnostics
    )


@pytest.mark.parametrize(
    ("reach", "contacts", "expected"),
    [
        (0.2, {"handle": 0, "door": 0}, "never_reached"),
        (0.03, {"handle": 0, "door": 0}, "no_contact"),
        (0.03, {"handle": 0, "door": 12}, "incomplete"),
        (0.01, {"handle": 40, "door": 0}, "incomplete"),
    ],
)
def test_a_task_with_nothing_to_carry_fails_by_reach_contact_or_progress(reach, contacts, expected):
    assert classify_failure(outcome("door", reach=reach, contacts=contacts), get_task("door")) == expected


def test_the_paper_tasks_keep_their_categories_with_several_watched_objects():
    stack = get_task("stack")
    held = {"grasp_steps": 40, "max_lift_m": 0.06}
    assert classify_failure(outcome("stack", reach=0.03), stack) == "grasp_miss"
    pushed = outcome("stack", reach=0.01, watched_displacement_m={"cubeB": 0.02}, **held)
    assert classify_failure(pushed, stack) == "pushed_target"
    touched = outcome("stack", reach=0.01, contacts={"cubeA": 30, "cubeB": 2}, **held)
    assert classify_failure(touched, stack) == "fingers_hit_target"
    assert classify_failure(outcome("stack", reach=0.01, **held), stack) == "misplaced"
    tool_hang = get_task("tool_hang")
    stand_moved = outcome("tool_hang", reach=0.01, watched_displacement_m={"stand": 0.0, "other": 0.5}, **held)
    assert classify_failure(stand_moved, tool_hang) == "pushed_target"  # any watched object counts


def arm(reach: float, **grasps: int) -> dict:
    """One arm's diagnostics on a two-arm task."""
    return {"finger_contact_steps": {}, "grasp_steps_by_object": grasps, "min_reach_distance_m": reach}


@pytest.mark.parametrize(
    ("second_arm", "expected"),
    [
        (arm(0.04), "grasp_miss"),  # came within 5 cm of the handle, never held it
        (arm(0.3), "never_reached"),
        (arm(0.01, handle=50), "lift_failed"),  # both held, nothing lost, no success
    ],
)
def test_a_two_arm_episode_fails_by_the_arm_that_never_held_its_object(second_arm, expected):
    """TwoArmHandover: arm 0 lifted the hammer 17 cm; what arm 1 did decides the category."""
    lifted = {"grasp_steps": 400, "max_lift_m": 0.17, "grasp_steps_by_object": {"hammer": 400, "handle": 400}}
    first_arm = arm(0.06, hammer=400, handle=400)
    record = outcome("two_arm_handover", reach=0.04, arms=[first_arm, second_arm], **lifted)
    assert classify_failure(record, get_task("two_arm_handover")) == expected


def test_the_seed_table_shows_each_objects_start_and_yaw_and_the_hint_can_name_a_yaw():
    outcomes = []
    for seed in range(24):
        record = outcome("nut_square", seed=seed)
        record.success = seed % 2 == 0
        record.failure_mode = None if record.success else "grasp_miss"
        record.initial_object_positions = {"nut": [-0.11, 0.12 + 0.01 * (seed % 3), 0.83], "peg": [0.23, 0.1, 0.85]}
        record.initial_object_yaws = {"nut": 1.0 if record.success else -1.0, "peg": 0.0}
        outcomes.append(record)
    table = seed_table(outcomes, FULL)
    assert "nut (-0.110, +0.120, +57)" in table  # 1 rad and "peg (+0.230, +0.100, +0)" in table
    assert "where nut's yaw relative to the gripper (deg) is at most -57.3" in initial_state_hint(outcomes)
    paper = seed_table(outcomes, PRESETS["paper"])
    assert "nut (" not in paper and "grasp_miss" not in paper and "best staged reward" in paper


def test_an_episode_summary_names_each_watched_objects_displacement_also_from_older_records():
    current = outcome("tool_hang", contacts={"stand": 0, "frame": 5, "tool": 0}, watched_displacement_m={"stand": 0.03})
    current.diagnostics["grasp_steps_by_object"] = {"frame": 20, "tool": 0}
    text = episode_summary(current, FULL, 100.0)
    assert "stand was displaced by up to 3.0 cm" in text and "(frame 20, tool 0)" in text
    older = outcome("stack", watched_object="cubeB", watched_displacement_m=0.015)  # as recorded before
    assert "cubeB was displaced by up to 1.5 cm" in episode_summary(older, FULL, 100.0)
    assert "displaced" not in episode_summary(current, PRESETS["standard"], 100.0)
