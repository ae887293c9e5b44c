"""TwoArmLift: two arms lift a pot by its two handles (two UR5e, robosuite's "opposed" placement).

Success (robosuite's): the pot's bottom more than 10 cm above the table top.
Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark runs TwoArmLift at 500 steps, 20 Hz).
Staged progress: robosuite's shaped reward (built with reward_shaping=True), normalised to [0, 1]: per arm
0.5 (1 - tanh(10 d)) for its distance d to its handle and 0.25 while it grasps that handle, plus up to 1.5
for lifting the pot (10 times its rise above 5 cm, to 20 cm) while it tilts less than 30 degrees, over 3;
1.0 at success. Arm 0 works on handle0, arm 1 on handle1.
Randomness: robosuite's placement sampler (the pot's x, y within 3 cm of the table's centre, its yaw
within 60 degrees of pi) and the robots' joint noise (the env's generator).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task


class TwoArmLift(Task):
    name = "two_arm_lift"
    robosuite_env = "TwoArmLift"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    arms = 2
    objects = ("pot", "handle0", "handle1")
    grasp_objects = ("handle0", "handle1")
    arm_objects = (("handle0",), ("handle1",))
    release_required = False
    env_kwargs: ClassVar[dict] = {"reward_shaping": True}  # staged progress reads its shaped reward
    success_text = "the pot's bottom is more than 10 cm above the table top (z > 0.90 m)"
    prompt_notes = (
        "A red pot, an open square box 14 cm across and 14 cm tall with 1 cm walls (RGB about (187, 63, 74) "
        "lit, (100, 34, 39) in shade), stands on a white table whose top is at z = 0.80 m; `pot_pos`, its "
        "centre, starts within 3 cm of (0, 0, 0.87) and the pot is turned 120 to 240 degrees about z. Two "
        "rectangular loop handles (bars 2 cm thick, at z = 0.93 m) stick out 9 cm from opposite walls, each "
        "loop 11 cm wide: handle0 is green (RGB about (98, 152, 102)) on arm 0's side (y -0.17 to -0.06 over "
        "30 resets), handle1 blue (RGB about (20, 127, 194)) on arm 1's side (y 0.06 to 0.18); `handle0_pos` "
        "and `handle1_pos` are the middles of the loops' outer bars, about 15.5 cm from the pot's centre. Arm "
        "0's base is at (0, -0.56, 0.912) and arm 1's at (0, 0.56, 0.912), facing each other across the "
        "table; the hands start about 23 cm either side of the pot, above it (arm 0 near (0.02, -0.23, 0.98), "
        "arm 1 near (-0.02, 0.22, 0.98)), fingers down. agentview (camera at (0.50, 0, 1.35), looking down 45 "
        "degrees towards -x) sees the table from the +x side: image right is +y (arm 1's side), image top is "
        "-x; the pot's centre within rows 113-131, columns 115-141, handle0 within rows 65-156, columns 40-98 "
        "and handle1 within rows 59-159, columns 154-214 over 30 resets."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return {"pot": env.pot_body_id}

    def object_positions(self, env) -> dict[str, np.ndarray]:
        return {
            "pot": env.sim.data.body_xpos[env.pot_body_id],
            "handle0": env._handle0_xpos,
            "handle1": env._handle1_xpos,
        }

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        handles = {"handle0": list(env.pot.handle0_geoms), "handle1": list(env.pot.handle1_geoms)}
        body = [geom for geom in env.pot.contact_geoms if geom not in handles["handle0"] + handles["handle1"]]
        return {"pot": body, **handles}

    def staged_reward(self, env) -> float:
        return 1.0 if self.success(env) else float(env.reward())

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        pot = object_positions["pot"]
        return FreeView(
            SIDE_CAMERA,
            tuple(float(v) for v in pot + np.array([0.0, 0.0, 0.1])),
            distance=1.3,
            azimuth=180.0,
            elevation=-25.0,
        )
