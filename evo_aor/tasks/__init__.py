"""Task adapters: one module per task, as in robosuite."""

from __future__ import annotations

from evo_aor.errors import UnknownTaskError
from evo_aor.tasks.base import AGENT_CAMERA, SIDE_CAMERA, SimState, Simulation, Task
from evo_aor.tasks.lift import Lift
from evo_aor.tasks.pick_place_can import PickPlaceCan
from evo_aor.tasks.stack import Stack

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (Lift, PickPlaceCan, Stack)}


def get_task(name: str) -> Task:
    """The task called `name` (lift, pick_place_can, stack)."""
    key = name.strip().lower().replace("-", "_")
    if key not in TASKS:
        raise UnknownTaskError(f"unknown task {name!r} (known: {', '.join(sorted(TASKS))})")
    return TASKS[key]()


__all__ = ["AGENT_CAMERA", "SIDE_CAMERA", "TASKS", "SimState", "Simulation", "Task", "UnknownTaskError", "get_task"]
