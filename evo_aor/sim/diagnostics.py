"""Post-episode analysis: the failure category of an episode and whether the arm oscillated."""

from __future__ import annotations

import numpy as np

from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import Task

REACH_TOLERANCE_M = 0.05
PUSH_TOLERANCE_M = 0.01
LIFT_MIN_M = 0.03


def classify_failure(outcome: EpisodeOutcome, task: Task) -> str:
    """The dominant failure mode of an unsuccessful episode, from the simulator's diagnostics.

    Tasks that carry objects: never_reached, grasp_miss, pushed_target, lift_failed, dropped (no
    release needed), never_released, fingers_hit_target, misplaced; on two-arm tasks an arm that
    never held one of its own objects makes the episode that arm's never_reached or grasp_miss,
    whatever the other arm did. Tasks with nothing to carry (a handle to work, a surface to wipe):
    never_reached, no_contact (the hand came close but touched none of the task's things),
    pushed_target, incomplete (touched, but success never held)."""
    if outcome.steps == 0:
        return "no_steps"
    if outcome.exceptions > 0.5 * outcome.steps:
        return "exceptions"
    d = outcome.diagnostics
    reached = outcome.min_eef_target_dist is not None and outcome.min_eef_target_dist <= REACH_TOLERANCE_M
    pushed = any(moved > PUSH_TOLERANCE_M for moved in d["watched_displacement_m"].values())
    if not task.grasp_objects:
        if not reached:
            return "never_reached"
        if not any(d["finger_contact_steps"].values()):
            return "no_contact"
        return "pushed_target" if pushed else "incomplete"
    if d["grasp_steps"] == 0:
        return "grasp_miss" if reached else "never_reached"
    if pushed:
        return "pushed_target"
    idle = _arms_without_a_grasp(d, task)
    if idle:
        closest = min(arm["min_reach_distance_m"] for arm in idle)
        return "grasp_miss" if closest <= REACH_TOLERANCE_M else "never_reached"
    if d["max_lift_m"] < LIFT_MIN_M:
        return "lift_failed"
    if not task.release_required:
        return "dropped" if d["grasp_losses"] else "lift_failed"
    if d["final_grasped"]:
        return "never_released"
    if any(d["finger_contact_steps"].get(name, 0) > 0 for name in task.watched_objects):
        return "fingers_hit_target"
    return "misplaced"


def _arms_without_a_grasp(diagnostics: dict, task: Task) -> list[dict]:
    """The per-arm diagnostics of the arms that never held one of their own objects (two-arm tasks)."""
    if task.arms == 1 or not task.arm_objects:
        return []
    return [
        arm
        for arm, names in zip(diagnostics["arms"], task.arm_objects, strict=True)
        if not any(arm["grasp_steps_by_object"].get(name, 0) for name in names)
    ]


def detect_oscillation(path: np.ndarray, window: int = 40, reversals: int = 6, min_speed: float = 0.001) -> bool:
    """True if, within some `window` steps, the end effector reversed direction `reversals` times
    along one axis while moving faster than `min_speed` metres per step (hunting, not a pick)."""
    if len(path) < 3:
        return False
    velocity = np.diff(path, axis=0)
    for axis in range(velocity.shape[1]):
        moving = np.abs(velocity[:, axis]) > min_speed
        signs = np.sign(velocity[moving, axis])
        steps = np.nonzero(moving)[0]
        flips = steps[1:][signs[1:] != signs[:-1]]  # step index of each reversal
        if len(flips) >= reversals and np.any(flips[reversals - 1 :] - flips[: len(flips) - reversals + 1] < window):
            return True
    return False
