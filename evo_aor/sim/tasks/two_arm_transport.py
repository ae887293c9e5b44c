"""TwoArmTransport (robomimic's Transport): move the hammer from the start bin into the target bin, and the
red cube from the target bin into the trash bin (two UR5e, robosuite's "opposed" placement).

Success (robosuite's): the hammer touching the target bin's base and the cube touching the trash bin's
base.
Horizon 700: robomimic's rollout horizon for Transport (proficient-human data).
Staged progress, a stand-in (robosuite's env has no shaped reward): half for the hammer, half for the
cube. Each half is 0.5 once the object is in its bin, otherwise 0.1 (1 - tanh(10 d)) for the nearest hand's
distance d to the object, 0.15 while a gripper holds it and 0.2 (1 - tanh(5 e)) for the object's distance e
to its bin's base; 1.0 at success.
Randomness: robosuite's placement samplers (every bin and the lid within 5 mm of their places, the hammer
turned within 30 degrees, the cube's yaw within 54 degrees) and the robots' joint noise.
"""

from __future__ import annotations

import math

import numpy as np

from evo_aor.sim.rendering import FreeView
from evo_aor.sim.tasks.base import SIDE_CAMERA, Task


class TwoArmTransport(Task):
    name = "two_arm_transport"
    robosuite_env = "TwoArmTransport"
    default_horizon = 700
    horizon_source = "robomimic (Transport)"
    arms = 2
    objects = ("payload", "lid", "trash", "target_bin", "trash_bin")
    grasp_objects = ("payload", "lid", "trash")
    arm_objects = (("lid", "payload"), ("trash", "payload"))
    success_text = (
        "the hammer (payload) lies in the target bin, touching its base, and the red cube (trash) lies in the "
        "trash bin, touching its base"
    )
    prompt_notes = (
        "Two white tables (top z = 0.80 m), each 80 cm along x and 30 cm along y, stand centred at (0, -0.45) "
        "on arm 0's side and at (0, 0.45) on arm 1's, 60 cm apart. Three open bins (30 x 30 cm, 15 cm tall, 1 "
        "cm walls, pinkish brown: RGB about (150, 102, 102) lit, (100, 68, 68) in shade) stand within 5 mm of "
        "their places: the start bin at (0.20, -0.45), closed by a lid of the same colour (30 x 30 x 1 cm, "
        "its top at z = 0.96 m, with a handle bar 8 cm long along y, 2 cm wide and 3 cm tall on its middle; "
        "`lid_pos` is the bar's centre, z 0.976), the target bin at (-0.20, 0.45) and the trash bin at (0.20, "
        "0.45); `target_bin_pos` and `trash_bin_pos` are the centres of their bases (z 0.806). The hammer "
        "(`payload`) lies in the start bin under the lid: a light-wood handle (RGB about (159, 130, 100) in "
        "the bin's shade), 3 cm thick and 20 cm long, lying within 30 degrees of the y axis, and a metal head "
        "across one end of it, its centre 11.7 cm from the handle's; `payload_pos` is the handle's centre, "
        "within 5 mm of (0.20, -0.45, 0.826). The trash is a 4 cm red wooden cube (RGB about (144, 47, 56)) "
        "on the target bin's base (`trash_pos` within 5 mm of (-0.20, 0.45, 0.831), its yaw within 54 "
        "degrees). Arm 0's base is at (0, -0.81, 0.912), its hand starting near (0.02, -0.48, 0.98), fingers "
        "down; arm 1's base is at (0, 0.81, 0.912), facing arm 0, its hand near (-0.02, 0.47, 0.98). The UR5e "
        "reaches about 0.85 m from its base. agentview (camera at (0.89, 0, 1.74), looking down 45 degrees "
        "towards -x) sees both tables from the +x side: image right is +y (arm 1's side), image top is -x; "
        "the start bin at the image's left edge with most of its lid outside the image (the lid's handle "
        "projects left of column 0), the target bin in the upper right (its base's centre near row 104, "
        "column 225, the cube within rows 99-100, columns 225-227 over 30 resets) and the trash bin at the "
        "lower right edge (its base's centre near row 174, column 249)."
    )

    def object_bodies(self, env) -> dict[str, int]:
        group, model = env.transport, env.sim.model
        parts = {
            "payload": group.payload,
            "lid": group.lid,
            "trash": group.trash,
            "target_bin": group.target_bin,
            "trash_bin": group.trash_bin,
        }
        return {name: model.body_name2id(part.root_body) for name, part in parts.items()}

    def object_positions(self, env) -> dict[str, np.ndarray]:
        group = env.transport
        return {
            "payload": group.payload_pos,
            "lid": group.lid_handle_pos,
            "trash": group.trash_pos,
            "target_bin": group.target_bin_pos,
            "trash_bin": group.trash_bin_pos,
        }

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        group = env.transport
        return {
            "payload": list(group.payload.contact_geoms),
            "lid": list(group.lid.contact_geoms),
            "trash": list(group.trash.contact_geoms),
            "start_bin": list(group.start_bin.contact_geoms),
            "target_bin": list(group.target_bin.contact_geoms),
            "trash_bin": list(group.trash_bin.contact_geoms),
        }

    def staged_reward(self, env) -> float:
        if self.success(env):
            return 1.0
        group = env.transport
        hands = [env.sim.data.site_xpos[robot.eef_site_id["right"]] for robot in env.robots]
        grippers = [robot.gripper["right"] for robot in env.robots]

        def half(position, geoms, done: bool, bin_position) -> float:
            if done:
                return 0.5
            reach = min(float(np.linalg.norm(hand - position)) for hand in hands)
            held = any(env._check_grasp(gripper=gripper, object_geoms=geoms) for gripper in grippers)
            to_bin = float(np.linalg.norm(position - bin_position))
            return 0.1 * (1 - math.tanh(10 * reach)) + 0.15 * held + 0.2 * (1 - math.tanh(5 * to_bin))

        payload = half(
            group.payload_pos, group.payload.contact_geoms, group.payload_in_target_bin, group.target_bin_pos
        )
        trash = half(group.trash_pos, group.trash.contact_geoms, group.trash_in_trash_bin, group.trash_bin_pos)
        return float(0.5 * payload + 0.5 * trash)

    def side_view(self, object_positions: dict[str, np.ndarray]) -> FreeView:
        centre = np.mean([object_positions[name] for name in ("payload", "target_bin")], axis=0)
        return FreeView(
            SIDE_CAMERA,
            tuple(float(v) for v in centre + np.array([0.0, 0.0, 0.1])),
            distance=1.8,
            azimuth=180.0,
            elevation=-30.0,
        )
