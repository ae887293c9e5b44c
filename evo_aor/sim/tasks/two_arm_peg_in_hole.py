"""TwoArmPegInHole: bring the peg held by arm 0 into the hole held by arm 1 (two UR5e with no grippers,
robosuite's "opposed" placement; each arm's action has 6 numbers, 12 in all).

Success (robosuite's): the peg's axis within about 18 degrees of the hole's (cos > 0.95), the peg's
centre within 6 cm of the hole's axis and between 12 cm before and 14 cm past the hole's centre along
the peg.
Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark runs TwoArmPegInHole at 500 steps, 20 Hz).
Staged progress: robosuite's shaped reward (built with reward_shaping=True), over its maximum 5:
1 - tanh(d) for the peg-to-hole distance, 1 - tanh of the perpendicular and of the parallel distance,
and the cosine between the two axes; 1.0 at success. Both arms' reach distance is the peg's centre to
the opening's centre (`hole_pos`, where robosuite's success measures from).
Randomness: only the robots' joint noise (the env's generator): the peg and hole are fixed to the hands.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task


class TwoArmPegInHole(Task):
    name = "two_arm_peg_in_hole"
    robosuite_env = "TwoArmPegInHole"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    arms = 2
    has_gripper = False
    hand = "no gripper (arm 0 holds a fixed peg, arm 1 a fixed square hole)"
    objects = ("peg", "hole")
    release_required = False
    env_kwargs: ClassVar[dict] = {"reward_shaping": True}  # staged progress reads its shaped reward
    success_text = (
        "the peg is in the hole: its axis within about 18 degrees of the hole's, its centre within 6 cm of the "
        "hole's axis and between 12 cm before and 14 cm past the hole's centre"
    )
    prompt_notes = (
        "There is no table object. Arm 0 (base at (0, -0.60, 0.912)) holds a green wooden peg (RGB about (51, "
        "79, 53)), a cylinder 4.9 cm across and 26 cm long fixed to its hand: at the start it hangs straight "
        "down, its centre (`peg_pos`) 13 cm below `obs.arms[0].eef_pos` (the hand near (0.02, -0.27, 1.12)). "
        "Arm 1 (base at (0, 0.60, 0.912)) holds a dark red square plate (RGB about (90, 29, 34)), 34 x 34 cm "
        "and 2 cm thick, with a 10 x 10 cm square hole through its middle; at the start the plate hangs "
        "upright below arm 1's hand (near (-0.02, 0.25, 1.13)), its faces towards +x and -x, so the hole's "
        "axis runs along x. `hole_pos` is the hole's centre, at x -0.04 to 0.00, y 0.24 to 0.29, z 0.94 to "
        "0.97 over 30 resets (only the arms' start poses vary). Success measures the peg's centre against the "
        "hole's axis and centre, and the peg's axis against the hole's. agentview (camera at (1.07, 0, 2.06), "
        "looking down 45 degrees towards -x) sees both arms from the +x side: image right is +y (arm 1's "
        "side), image top is -x; the peg's centre within rows 126-133, columns 68-77 and the hole's centre "
        "within rows 125-134, columns 175-185 over 30 resets."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return {"peg": env.peg_body_id, "hole": env.hole_body_id}

    def object_positions(self, env) -> dict[str, np.ndarray]:
        # The hole's body origin is at the plate's edge; success measures from the opening's centre.
        data = env.sim.data
        hole_axes = data.body_xmat[env.hole_body_id].reshape(3, 3)
        opening = data.body_xpos[env.hole_body_id] + hole_axes @ np.array([0.1, 0.0, 0.0])
        return {"peg": data.body_xpos[env.peg_body_id], "hole": opening}

    def arm_reach_distance(self, env, arm: int, eef: np.ndarray) -> float:
        positions = self.object_positions(env)
        return float(np.linalg.norm(positions["peg"] - positions["hole"]))

    def hand_geoms(self, env, arm: int) -> list[str]:
        return list((env.peg if arm == 0 else env.hole).contact_geoms)

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {"peg": list(env.peg.contact_geoms), "hole": list(env.hole.contact_geoms)}

    def staged_reward(self, env) -> float:
        return 1.0 if self.success(env) else float(env.reward())

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        centre = 0.5 * (object_positions["peg"] + object_positions["hole"])
        return FreeView(SIDE_CAMERA, tuple(float(v) for v in centre), distance=1.2, azimuth=180.0, elevation=-15.0)
