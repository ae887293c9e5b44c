"""What the simulator's truth showed over one episode, for the outcome's diagnostics: finger contacts,
grasps and drops, lift, how far watched objects moved, the best staged reward and the closest reach.
The evaluator keeps it; the policy program never sees any of it."""

from __future__ import annotations

import numpy as np

from evo_aor.sim.tasks import SimState, Task
from evo_aor.sim.tasks.base import ArmState


class TruthRecord:
    """Updated with the simulator's state after every step; `update` returns what just happened."""

    def __init__(self, task: Task, initial: SimState):
        self.task, self.initial, self.final = task, initial, initial
        self.contact_steps = dict.fromkeys(initial.finger_contacts, 0)
        self.first_contact: dict[str, int | None] = dict.fromkeys(initial.finger_contacts, None)
        self.grasp_steps = 0
        self.grasp_steps_by_object = dict.fromkeys(task.grasp_objects, 0)
        self.first_grasp: int | None = None
        self.grasp_losses = 0
        self.was_holding = False
        self.rest_z = {name: float(initial.object_positions[name][2]) for name in task.grasp_objects}
        self.max_lift = 0.0
        self.max_displacement = dict.fromkeys(task.watched_objects, 0.0)
        self.best_staged = initial.staged_reward
        self.min_dist = float("inf")
        self.arm_records = [_ArmRecord(arm) for arm in initial.arms] if task.arms > 1 else []

    def update(self, step: int, state: SimState) -> list[str]:
        """Take in the state after `step`; the events it shows, in order: "touch" (a first touch of an
        object that must not move), "grasp", "drop"."""
        events = []
        for name, touching in state.finger_contacts.items():
            if touching:
                self.contact_steps[name] += 1
                if self.first_contact[name] is None:
                    self.first_contact[name] = step
                    if name in self.task.watched_objects:
                        events.append("touch")
        for name, grasped in state.grasped.items():
            self.grasp_steps_by_object[name] += grasped
        if state.holding:
            self.grasp_steps += 1
            if self.first_grasp is None:
                self.first_grasp = step
            if not self.was_holding:
                events.append("grasp")
        elif self.was_holding:
            self.grasp_losses += 1
            events.append("drop")
        self.was_holding = state.holding
        # Objects are placed about 1 cm above the table and drop at the start: heights are measured
        # from the lowest point seen so far (the resting height), displacement in x-y only.
        for name in self.rest_z:
            height = float(state.object_positions[name][2])
            self.rest_z[name] = min(self.rest_z[name], height)
            self.max_lift = max(self.max_lift, height - self.rest_z[name])
        for name in self.max_displacement:
            moved = state.object_positions[name][:2] - self.initial.object_positions[name][:2]
            self.max_displacement[name] = max(self.max_displacement[name], float(np.linalg.norm(moved)))
        self.best_staged = max(self.best_staged, state.staged_reward)
        self.min_dist = min(self.min_dist, state.reach_distance)
        for record, arm in zip(self.arm_records, state.arms[: len(self.arm_records)], strict=True):
            record.update(arm)
        self.final = state
        return events

    def diagnostics(self) -> dict:
        """The outcome's `diagnostics`."""
        return {
            "finger_contact_steps": self.contact_steps,
            "first_finger_contact": self.first_contact,
            "grasp_steps": self.grasp_steps,  # steps holding any grasp object
            "grasp_steps_by_object": self.grasp_steps_by_object,
            "first_grasp_step": self.first_grasp,
            "grasp_losses": self.grasp_losses,
            "max_lift_m": round(self.max_lift, 4),
            "watched_displacement_m": {k: round(v, 4) for k, v in self.max_displacement.items()},  # x-y
            "final_object_positions": rounded_positions(self.final.object_positions),
            "final_grasped": self.final.holding,
            **({"arms": [record.diagnostics() for record in self.arm_records]} if self.arm_records else {}),
        }


class _ArmRecord:
    """One arm's share of a two-arm episode: what its hand touched and held, how close it came, its progress."""

    def __init__(self, initial: ArmState):
        self.contact_steps = dict.fromkeys(initial.finger_contacts, 0)
        self.grasp_steps = dict.fromkeys(initial.grasped, 0)
        self.min_dist = float("inf")
        self.best_progress = initial.progress

    def update(self, arm: ArmState) -> None:
        for name, touching in arm.finger_contacts.items():
            self.contact_steps[name] += touching
        for name, grasped in arm.grasped.items():
            self.grasp_steps[name] += grasped
        self.min_dist = min(self.min_dist, arm.reach_distance)
        self.best_progress = max(self.best_progress, arm.progress)

    def diagnostics(self) -> dict:
        return {
            "finger_contact_steps": self.contact_steps,
            "grasp_steps_by_object": self.grasp_steps,
            "min_reach_distance_m": round(self.min_dist, 4),
            "best_progress": round(self.best_progress, 4),
        }


def rounded_positions(positions: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """Object positions as JSON lists, to 0.01 mm."""
    return {name: [round(float(v), 5) for v in pos] for name, pos in positions.items()}
