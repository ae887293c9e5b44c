"""Door: open robosuite's latched door (UR5e, default OSC_POSE, default Door kwargs: `use_latch=True`).

Success (robosuite's): the door's hinge angle exceeds 0.3 rad. The latch holds the door shut until
the handle is turned.
Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark runs Door at 500 steps, 20 Hz).
Staged progress, a stand-in (robosuite's shaped reward has a reach and a handle-turn term, nothing
for the swing): 0.25 (1 - tanh(10 d)) for the end effector's distance d to the handle, plus 0.25
|handle angle| / (pi/2) (robosuite's two terms), plus 0.45 hinge angle / 0.3 rad; 1.0 at success.
Randomness: the door's placement sampler (robosuite's UniformRandomSampler: x, y and yaw), drawn into
the model's body pose at reset, and the robot's joint noise (the env's generator).
"""

from __future__ import annotations

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task

SUCCESS_HINGE_RAD = 0.3


class Door(Task):
    name = "door"
    robosuite_env = "Door"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    objects = ("handle",)
    release_required = False
    success_text = "the door has swung open by more than 0.3 rad (17 degrees) about its hinge"
    prompt_notes = (
        "A dark brown wooden door (44 cm wide, 58 cm tall, 4 cm thick; its centre near (-0.20, -0.34, 1.10)) "
        "stands between two grey posts on a white table whose top is at z = 0.80 m. Its face points along +y "
        "(towards y = 0) and it turns about a vertical hinge at its x = -0.45 edge, opening towards +y (hinge "
        "range 0 to 0.4 rad). The handle is a brass-coloured (RGB about (115, 85, 45)) horizontal lever, 15 cm "
        "long and 3 x 4 cm thick, at z = 1.075 m, held about 8 cm in front of the door's +y face by a round hub "
        "(5 cm across) near the door's x = -0.02 edge; the lever points from the hub towards -x. `handle_pos` is "
        "a point on the lever 2.5 cm in from its free end: x -0.16 to -0.12, y -0.26 to -0.24, z 1.075 over "
        "200 resets (the door's position "
        "varies by 2 cm and its yaw over 14 degrees). The handle turns about the hub's axis (horizontal, "
        "perpendicular to the door); the latch keeps the door shut until the handle is turned about 1.2 rad (70 "
        "degrees) from rest, either way. agentview (camera at (0.60, 0, 1.59), looking down about 40 degrees "
        "towards -x) faces the robot: image right is +y, so the door is at the image's left edge, mostly out of "
        "view, the handle within rows 93-149, columns 0-54 over 30 resets. The UR5e base is at (-0.56, 0, 0.912)."
    )

    def object_bodies(self, env) -> dict[str, int]:
        # The door leaf's body: the handle turns with it about the hinge (the handle's own body also
        # turns about the lever's axis).
        return {"handle": env.object_body_ids["door"]}

    def object_positions(self, env) -> dict[str, np.ndarray]:
        return {"handle": env.sim.data.site_xpos[env.door_handle_site_id]}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        prefix = env.door.naming_prefix
        return {
            "handle": [f"{prefix}handle", f"{prefix}handle_base"],
            "door": [f"{prefix}panel", f"{prefix}r_frame", f"{prefix}l_frame"],
        }

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        data = env.sim.data
        reach = 0.25 * (1 - np.tanh(10.0 * env._gripper_to_handle))
        turn = float(np.clip(0.25 * abs(data.qpos[env.handle_qpos_addr] / (0.5 * np.pi)), 0.0, 0.25))
        swing = 0.45 * float(np.clip(data.qpos[env.hinge_qpos_addr] / SUCCESS_HINGE_RAD, 0.0, 1.0))
        return float(reach + turn + swing)

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        handle = object_positions["handle"]
        return FreeView(SIDE_CAMERA, tuple(float(v) for v in handle), distance=0.9, azimuth=135.0, elevation=-20.0)
