"""What NutAssemblySquare and NutAssemblyRound share: one nut to fit over its peg, and let go.

robosuite's NutAssembly in single-object mode 2 (`NutAssemblySquare`, `NutAssemblyRound`): the other
nut is moved out of the scene, both pegs stay. Success (robosuite's): the nut's centre within 3 cm
of its peg's axis in x and y, below 5 cm above the table top, and the end effector more than about
4.2 cm from the nut's centre (robosuite's reach term 1 - tanh(10 d) under 0.6).
Staged progress: robosuite's staged rewards (reach 0.1, grasp 0.35, lift 0.5, hover over the peg
0.7) scaled to 0.9, 0.95 once the nut is down around the peg with the hand still near it, 1.0 at success.
Randomness: robosuite's placement samplers (the nut's x, y and yaw, uniform), the robot's joint
noise (the env's generator).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task

HOVER_STAGE = 0.7  # robosuite's top stage before success


class NutAssembly(Task):
    """A nut-on-peg task; subclasses name the nut (robosuite's object name) and its peg's body."""

    robosuite_nut: ClassVar[str]  # "SquareNut" or "RoundNut"
    peg_body: ClassVar[str]  # "peg1" (square) or "peg2" (round)
    objects = ("nut", "peg")
    grasp_objects = ("nut",)

    def object_bodies(self, env) -> dict[str, int]:
        return {"nut": env.obj_body_id[self.robosuite_nut], "peg": env.sim.model.body_name2id(self.peg_body)}

    def reach_points(self, env) -> dict[str, np.ndarray]:
        # robosuite's reach term measures to the nut's handle.
        return {"nut": env.sim.data.site_xpos[env.object_site_ids[env.nut_id]]}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {"nut": list(env.nuts[env.nut_id].contact_geoms)}  # the pegs' geoms have no names

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        if env.on_peg(env.sim.data.body_xpos[env.obj_body_id[self.robosuite_nut]], env.nut_id):
            return 0.95
        return float(max(env.staged_rewards()) / HOVER_STAGE * 0.9)

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        # From the side facing +y, the nut's start and the peg both in view, the peg in the middle.
        peg = object_positions["peg"]
        return FreeView(
            SIDE_CAMERA, (float(peg[0]) - 0.12, float(peg[1]), 0.9), distance=0.8, azimuth=90.0, elevation=-15.0
        )
