"""PickPlaceCan: move the can into its bin quadrant and let go.

Success (robosuite's): can inside x in (0.100, 0.295), y in (0.280, 0.525), z in (0.8, 0.9) and the
gripper more than about 4 cm from it. The can renders red in agentview; the bin has a red marker.
Horizon 1000: robosuite's default for the env.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import Task
from evo_aor.sim.tasks.pick_place import BINS_VIEW


class PickPlaceCan(Task):
    name = "pick_place_can"
    robosuite_env = "PickPlace"
    default_horizon = 1000
    horizon_source = "robosuite's default"
    objects = ("can",)
    grasp_objects = ("can",)
    success_text = (
        "the can stands inside its bin quadrant (x 0.10-0.295 m, y 0.28-0.525 m) and the gripper has let go of it"
    )
    prompt_notes = (
        "The can renders RED in agentview (not silver); the bins also carry a small red marker. The can starts at "
        "x 0.0-0.2, y -0.4 to -0.1 on the left table (top about z 0.82); its target quadrant is the bin region "
        "x 0.10-0.295, y 0.28-0.525, and the gripper must end more than about 4.2 cm from the can. The UR5e base is "
        "at (-0.5, -0.1, 0.912)."
    )
    env_kwargs: ClassVar[dict] = {"single_object_mode": 2, "object_type": "can"}

    def object_bodies(self, env) -> dict[str, int]:
        return {"can": env.obj_body_id["Can"]}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        can = next(obj for obj in env.objects if obj.name == "Can")
        return {"can": list(can.contact_geoms)}

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        return BINS_VIEW

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        # robosuite's stages top out at 0.7 (hovering over the bin).
        return float(max(env.staged_rewards()) / 0.7 * 0.95)
