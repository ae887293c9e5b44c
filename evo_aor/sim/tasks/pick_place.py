"""PickPlace: put all four objects (milk, bread, cereal, can) into their bin quadrants and let go.

robosuite's PickPlace with its defaults (`single_object_mode=0`). Success (robosuite's): every object
inside its own quadrant of the right-hand bin (x-y within the quadrant, z less than 10 cm above the
bin's base) with the end effector more than about 4.2 cm from it (robosuite's reach term under 0.6).
Horizon 1000: robosuite's default for the env (its v1.0 benchmark ran only single-object variants).
Staged progress: one per object in its bin, plus robosuite's staged rewards for the objects still
out (reach 0.1, grasp 0.35, lift 0.5, hover over the bin 0.7, scaled to 0.95), all divided by four;
1.0 at success.
Randomness: robosuite's placement samplers (x, y and yaw of the four objects, uniform over the
left bin, rejection-sampled so they do not overlap), the robot's joint noise (the env's generator).
"""

from __future__ import annotations

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task

HOVER_STAGE = 0.7  # robosuite's top stage before an object counts as in its bin
ROBOSUITE_NAMES = {"milk": "Milk", "bread": "Bread", "cereal": "Cereal", "can": "Can"}
# Objects travel from the left bin (y < 0) into the right one (y > 0): both bins, from in front of the robot.
BINS_VIEW = FreeView(SIDE_CAMERA, (0.1, 0.0, 0.85), distance=1.3, azimuth=180.0, elevation=-35.0)


class PickPlace(Task):
    name = "pick_place"
    robosuite_env = "PickPlace"
    default_horizon = 1000
    horizon_source = "robosuite's default"
    objects = tuple(ROBOSUITE_NAMES)
    grasp_objects = tuple(ROBOSUITE_NAMES)
    success_text = (
        "each of the four objects (milk, bread, cereal, can) is inside its own quadrant of the right-hand bin, "
        "less than 10 cm above the bin's floor, with the gripper more than about 4.2 cm from it"
    )
    prompt_notes = (
        "Two bins stand side by side, their floors at z = 0.82 m and their walls 10 cm tall: the left bin (light "
        "wood) inside x -0.10 to 0.30, y -0.50 to 0.00, and the right bin (dark wood) inside x -0.10 to 0.30, y "
        "0.03 to 0.53, split by 10 cm walls at x = 0.10 and y = 0.28 into four quadrants. The four objects start "
        "in the left bin at x -0.02 to 0.22, y -0.42 to -0.08 (their centres, over 200 resets), at any yaw, not "
        "overlapping: the milk carton (white-grey, 4.9 x 4.9 cm, 14.4 cm tall), the bread (brown, RGB about (100,"
        " 42, 12); 4.9 x 4.1 x 4.8 cm), the cereal box (printed red-orange, 4.3 x 10.3 cm, 15 cm tall) and the "
        "can (red, RGB about (128, 35, 42); 5 cm across, 8 cm tall). Each quadrant of the right bin holds a grey "
        "see-through replica of the object that belongs there: milk x -0.095 to 0.10, y 0.035 to 0.28; bread x "
        "0.10 to 0.295, y 0.035 to 0.28; cereal x -0.095 to 0.10, y 0.28 to 0.525; can x 0.10 to 0.295, y 0.28 to"
        " 0.525. agentview (camera at (1.0, 0, 1.75), looking down 45 degrees towards -x) sees both bins, the "
        "left one in the image's left half and the right one in its right half; image right is +y, image top is "
        "-x. In about 5 of 100 resets the bread, and in 2 the can, is hidden from agentview behind another "
        "object; in about 1 of 100 the milk carton falls over as it settles. The UR5e base is at (-0.5, -0.1, "
        "0.912)."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return {name: env.obj_body_id[robosuite_name] for name, robosuite_name in ROBOSUITE_NAMES.items()}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        by_name = {obj.name: obj for obj in env.objects}
        return {name: list(by_name[robosuite_name].contact_geoms) for name, robosuite_name in ROBOSUITE_NAMES.items()}

    def staged_reward(self, env) -> float:
        if self.success(env):  # also refreshes robosuite's objects_in_bins
            return 1.0
        placed = float(np.sum(env.objects_in_bins))
        return float((placed + 0.95 * max(env.staged_rewards()) / HOVER_STAGE) / len(ROBOSUITE_NAMES))

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        return BINS_VIEW
