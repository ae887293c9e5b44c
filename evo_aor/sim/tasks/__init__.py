"""Task adapters: one module per task, as in robosuite."""

from __future__ import annotations

from evo_aor.errors import UnknownTaskError
from evo_aor.sim.tasks.base import AGENT_CAMERA, SIDE_CAMERA, SimState, Simulation, Task
from evo_aor.sim.tasks.door import Door
from evo_aor.sim.tasks.lift import Lift
from evo_aor.sim.tasks.nut_round import NutRound
from evo_aor.sim.tasks.nut_square import NutSquare
from evo_aor.sim.tasks.pick_place import PickPlace
from evo_aor.sim.tasks.pick_place_can import PickPlaceCan
from evo_aor.sim.tasks.stack import Stack
from evo_aor.sim.tasks.tool_hang import ToolHang
from evo_aor.sim.tasks.two_arm_handover import TwoArmHandover
from evo_aor.sim.tasks.two_arm_lift import TwoArmLift
from evo_aor.sim.tasks.two_arm_peg_in_hole import TwoArmPegInHole
from evo_aor.sim.tasks.two_arm_transport import TwoArmTransport
from evo_aor.sim.tasks.wipe import Wipe

# The paper's three tasks, the rest of robosuite's single-arm manipulation suite, then its two-arm tasks.
TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (
        Lift,
        PickPlaceCan,
        Stack,
        Door,
        NutSquare,
        NutRound,
        PickPlace,
        Wipe,
        ToolHang,
        TwoArmLift,
        TwoArmHandover,
        TwoArmPegInHole,
        TwoArmTransport,
    )
}


def get_task(name: str) -> Task:
    """The task called `name` (one of TASKS: lift, stack, door, nut_square, ...)."""
    key = name.strip().lower().replace("-", "_")
    if key not in TASKS:
        raise UnknownTaskError(f"unknown task {name!r} (known: {', '.join(sorted(TASKS))})")
    return TASKS[key]()


__all__ = ["AGENT_CAMERA", "SIDE_CAMERA", "TASKS", "SimState", "Simulation", "Task", "UnknownTaskError", "get_task"]
