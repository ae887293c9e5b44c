"""TwoArmHandover: one arm picks the hammer up off the table and hands it to the other (two UR5e,
robosuite's "opposed" placement).

Success (robosuite's): arm 1 grasps the hammer's handle, arm 0 touches the hammer nowhere, and the
hammer is more than 10 cm above the table top.
Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark runs TwoArmHandover at 500 steps, 20 Hz).
Staged progress: robosuite's shaped reward (built with reward_shaping=True), over its maximum 2: arm 0
reaching the handle (up to 0.25), arm 0 grasping the hammer (0.5), the hammer lifted with arm 1
approaching (1.0 to 1.25), both arms holding it (1.5); 1.0 at success.
Randomness: robosuite's placement sampler (the hammer's x within 10 cm and y within 5 cm of the
table's centre, a random rotation about its long axis... see the task notes) and the robots' joint noise.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task


class TwoArmHandover(Task):
    name = "two_arm_handover"
    robosuite_env = "TwoArmHandover"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    arms = 2
    objects = ("hammer", "handle")
    grasp_objects = ("hammer", "handle")
    arm_objects = (("handle",), ("handle",))
    release_required = False
    env_kwargs: ClassVar[dict] = {"reward_shaping": True}  # staged progress reads its shaped reward
    success_text = (
        "arm 1's gripper holds the hammer by its handle, arm 0 touches the hammer nowhere, and the hammer is "
        "more than 10 cm above the table top"
    )
    prompt_notes = (
        "A hammer lies on its side on a narrow white table (top z = 0.80 m; 80 cm along x, 30 cm along y, "
        "centred at (0, -0.45)) on arm 0's side. Its handle is light wood (RGB about (214, 180, 142)), a "
        "square bar 3.6 cm thick and 14 cm long; `handle_pos` and `hammer_pos` are both the handle's centre "
        "(z 0.818), at x -0.10 to 0.10, y -0.50 to -0.40, the hammer turned to any heading in the table's "
        "plane (over 30 resets). Its grey metal head (8.4 x 4.2 x 4.2 cm, a face on one side and a claw on "
        "the other) sits across one end of the handle, its centre 9 cm from the handle's centre. Arm 0's base "
        "is at (0, -0.81, 0.912), its hand starting above the table near (0.02, -0.48, 0.98), fingers down; "
        "arm 1's base is at (0, 0.81, 0.912), facing arm 0, its hand near (-0.02, 0.47, 0.98), 0.8-0.95 m "
        "from where the handle lies, beyond the table's far edge (y = -0.30). The UR5e reaches about 0.85 m "
        "from its base. agentview (camera at (0.89, 0, 1.74), looking down 45 degrees towards -x) sees the "
        "table at the image's left edge and the floor beyond it: image right is +y (arm 1's side), image top "
        "is -x; the handle's centre is within rows 117-151, columns 3-33 over 30 resets, and part of the "
        "hammer can lie outside the image."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return {"hammer": env.hammer_body_id}

    def object_positions(self, env) -> dict[str, np.ndarray]:
        return {"hammer": env._hammer_pos, "handle": env._handle_xpos}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {"hammer": list(env.hammer.all_geoms), "handle": list(env.hammer.handle_geoms)}

    def staged_reward(self, env) -> float:
        return 1.0 if self.success(env) else float(env.reward())

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        hammer = object_positions["hammer"]
        return FreeView(
            SIDE_CAMERA,
            tuple(float(v) for v in hammer + np.array([0.0, 0.0, 0.15])),
            distance=1.4,
            azimuth=180.0,
            elevation=-20.0,
        )
