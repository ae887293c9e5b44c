"""Stack, the way the AOR paper's agent ended up doing it: a centred top-down place with the gripper
at a fixed yaw (fingers along world y), with cubeB's position frozen once cubeA is in the hand.

Vision: red cubeA and green cubeB by colour, largest blob each; the median of the blob's top-face
points (back-projected with the depth image) gives x-y, the top height minus the half-size gives z.
Only points just above the table count, because the UR5e's links are green too.
Phases: reach (hover above cubeA) -> descend -> grasp (stationary close) -> lift -> carry (above
cubeB) -> place (lower until cubeA sits on cubeB) -> release -> retract -> done.
The gripper never turns, so when the cubes are rotated the fingers may land on an edge of cubeA or
brush cubeB while placing: the failure the paper could not get rid of.
"""

import numpy as np

from evo_aor.vision import (
    backproject_mask,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    orientation_action,
    param_values,
    quat_to_matrix,
    red_mask,
    rotation_vector,
    yaw_matrix,
)

STRATEGY = "centred top-down place with a layout-aware finger axis: turn the hand 90 degrees when cubeB sits on the finger axis next to cubeA, retry turned if the descent stalls"

PARAMS = {
    "hover_height": (0.08, 0.04, 0.15),  # m above cubeA's centre before descending
    "gain": (10.0, 4.0, 20.0),  # action per metre of position error
    "smoothing": (0.5, 0.2, 1.0),  # EMA weight of the new action
    "xy_tolerance": (0.006, 0.002, 0.015),  # m, alignment before descending
    "grasp_z_offset": (0.0, -0.01, 0.015),  # m, eef height relative to cubeA's centre at grasp
    "grasp_steps": (15, 5, 30),  # steps holding still while the fingers close
    "carry_height": (0.95, 0.9, 1.05),  # m, height of the carry to cubeB
    "place_clearance": (0.004, 0.0, 0.02),  # m, cubeA's bottom above cubeB's top at release
    "release_steps": (10, 4, 30),
    "retract_height": (0.1, 0.05, 0.2),
    "clear_width": (0.05, 0.03, 0.08),  # m, cubeB this close to the finger axis blocks a finger
    "block_distance": (0.13, 0.08, 0.2),  # m, cubeB farther than this from cubeA never blocks
    "rot_gain": (0.6, 0.2, 1.5),  # orientation_action gain while turning / holding the turn
    "yaw_tolerance": (0.06, 0.02, 0.15),  # rad, orientation error allowed before descending
    "descend_timeout": (60, 30, 150),  # steps in descend before backing up and toggling the turn
}
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025


def locate(camera, mask, depth, half_size):
    """Centre of a cube from its blob: median top-face x-y, top height minus the half-size."""
    blob = largest_component(mask)
    if blob is None:
        return None
    points = backproject_mask(camera, blob, depth)
    if points is None:
        return None
    points = points[points[:, 2] < TABLE_Z + 2 * half_size + 0.01]  # cubes only, not the arm
    if len(points) < 10:
        return None
    top = np.percentile(points[:, 2], 90)
    face = points[points[:, 2] > top - 0.004]
    x, y = np.median(face[:, 0]), np.median(face[:, 1])
    return np.array([x, y, top - half_size])


class Vision:
    def reset(self, camera):
        self.camera = camera
        self.cube_a = None
        self.cube_b = None
        self.frozen_b = False

    def __call__(self, obs):
        # Look only while the hand is high or far: near the cubes the fingers hide them.
        near = self.cube_a is not None and np.linalg.norm(obs.eef_pos[:2] - self.cube_a[:2]) < 0.08
        look = obs.step < 3 or (not near and obs.eef_pos[2] > TABLE_Z + 0.12 and obs.step % 10 == 0)
        if look:
            rgb, depth = obs.frame()
            a = locate(self.camera, red_mask(rgb), depth, HALF_A)
            if a is not None and obs.gripper_qpos[0] < 0.3:  # not while holding it
                self.cube_a = a
            if not self.frozen_b:
                b = locate(self.camera, green_mask(rgb), depth, HALF_B)
                if b is not None:
                    self.cube_b = b
        if obs.gripper_qpos[0] > 0.3:  # holding cubeA: cubeB is frozen for the place
            self.frozen_b = self.cube_b is not None
        return {
            "cubeA_pos": self.cube_a,
            "cubeA_detected": self.cube_a is not None,
            "cubeB_pos": self.cube_b,
            "cubeB_detected": self.cube_b is not None,
            "eef_pos": obs.eef_pos,
            "eef_quat": obs.eef_quat,
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.R0 = None
        self.target_R = None
        self.turned = False
        self.yaw_chosen = False
        self.descend_timer = 0
        self.retries = 0

    def turn(self, turned):
        """Aim the hand at its start orientation, or at it turned 90 degrees about the vertical."""
        if self.R0 is None:
            return
        self.turned = turned
        self.target_R = yaw_matrix(np.pi / 2) @ self.R0 if turned else self.R0

    def choose_yaw(self, a, b, quat):
        """Turn the fingers 90 degrees when cubeB sits on the fixed finger axis next to cubeA."""
        d = (b - a)[:2]
        dist = float(np.linalg.norm(d))
        if dist < 1e-6 or dist > P["block_distance"]:
            return
        axis = np.asarray(finger_axis(gripper_yaw(quat)), dtype=float)[:2]
        along = abs(float(axis[0] * d[0] + axis[1] * d[1]))
        perp = abs(float(axis[0] * d[1] - axis[1] * d[0]))
        if perp < P["clear_width"] and along > perp:
            self.turn(True)

    def rot_error(self, quat):
        if self.target_R is None or quat is None:
            return 0.0
        R = quat_to_matrix(np.asarray(quat, dtype=float))
        return float(np.linalg.norm(rotation_vector(self.target_R @ R.T)))

    def move(self, eef, target, gripper):
        raw = np.zeros(7)
        raw[:3] = np.clip(P["gain"] * (np.asarray(target) - eef), -1.0, 1.0)
        raw[6] = gripper
        alpha = P["smoothing"]
        action = alpha * raw + (1 - alpha) * self.last
        action[6] = gripper
        self.last = action
        return list(action)

    def hold(self, gripper):
        self.last = np.zeros(7)
        self.last[6] = gripper
        return list(self.last)

    def get_action(self, f):
        quat = f.get("eef_quat")
        if quat is not None:
            quat = np.asarray(quat, dtype=float)
            if self.R0 is None:
                self.R0 = quat_to_matrix(quat)
        if not self.yaw_chosen and quat is not None and f["cubeA_pos"] is not None and f["cubeB_pos"] is not None:
            self.yaw_chosen = True
            self.choose_yaw(np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"]), quat)
        action = self.act(f, quat)
        if self.target_R is not None and quat is not None:
            eef = np.asarray(f["eef_pos"])
            low = (
                self.phase == "reach"
                and f["cubeA_pos"] is not None
                and eef[2] < f["cubeA_pos"][2] + P["hover_height"] - 0.03
            )
            if not low:  # turn only once the hand is up, clear of the cubes
                action[3:6] = [float(v) for v in orientation_action(quat, self.target_R, P["rot_gain"])]
        return action

    def act(self, f, quat):
        eef = np.asarray(f["eef_pos"])
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"])
        if self.phase == "reach":
            target = a + np.array([0.0, 0.0, P["hover_height"]])
            aligned = self.rot_error(quat) < P["yaw_tolerance"]
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"] and abs(target[2] - eef[2]) < 0.01 and aligned:
                self.phase, self.descend_timer = "descend", 0
            return self.move(eef, target, -1.0)
        if self.phase == "descend":
            self.descend_timer += 1
            if self.descend_timer > P["descend_timeout"] and self.retries < 3:
                # Blocked on the way down (a finger on cubeB): back up and turn the fingers 90 degrees.
                self.retries += 1
                self.turn(not self.turned)
                self.phase = "reach"
                return self.move(eef, a + np.array([0.0, 0.0, P["hover_height"]]), -1.0)
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            if abs(target[2] - eef[2]) < 0.004:
                self.phase, self.timer = "grasp", 0
            return self.move(eef, target, -1.0)
        if self.phase == "grasp":
            self.timer += 1
            if self.timer > P["grasp_steps"]:
                self.phase = "lift"
            return self.hold(1.0)
        if self.phase == "lift":
            if eef[2] > P["carry_height"] - 0.01:
                self.phase = "carry"
            return self.move(eef, np.array([eef[0], eef[1], P["carry_height"]]), 1.0)
        if self.phase == "carry":
            target = np.array([b[0], b[1], P["carry_height"]])
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]:
                self.phase = "place"
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array([b[0], b[1], b[2] + HALF_B + HALF_A + P["place_clearance"]])
            return self.move(eef, target, 1.0)
        if self.phase == "place":
            if abs(self.place_target[2] - eef[2]) < 0.004:
                self.phase, self.timer = "release", 0
            return self.move(eef, self.place_target, 1.0)
        if self.phase == "release":
            self.timer += 1
            if self.timer > P["release_steps"]:
                self.phase = "retract"
            return self.hold(-1.0)
        if self.phase == "retract":
            target = self.place_target + np.array([0.0, 0.0, P["retract_height"]])
            if eef[2] > target[2] - 0.01:
                self.phase = "done"
            return self.move(eef, target, -1.0)
        return self.hold(-1.0)
