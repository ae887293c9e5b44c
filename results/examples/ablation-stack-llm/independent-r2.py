"""Stack: a centred top-down place, with cubeB's position frozen once cubeA is in the hand.

Vision: red cubeA and green cubeB by colour, largest blob each; the median of the blob's top-face
points (back-projected with the depth image) gives x-y, the top height minus the half-size gives z.
Only points just above the table count, because the UR5e's links are green too.
Phases: reach (hover above cubeA) -> descend -> grasp (stationary close) -> lift -> carry (above
cubeB) -> place (lower until cubeA sits on cubeB) -> release -> retract -> done.
The gripper keeps its initial yaw unless cubeB lies close along the finger-closing axis, in which case
it turns 90 degrees about the vertical during reach so that no finger comes down on cubeB.
A stall detector (eef height not changing) ends descend (grasp if close, else retry turned) and place
(release when the held cube already rests on cubeB).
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

STRATEGY = "centred top-down place with the fingers turned 90 degrees when cubeB lies along the finger axis, plus stall-triggered grasp/release and a re-orient retry"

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
    "turn_distance": (0.10, 0.06, 0.16),  # m, turn the fingers when cubeB is closer than this
    "rot_gain": (0.8, 0.3, 1.5),  # orientation gain (1.0 closes the error in one step)
    "rot_tolerance": (0.08, 0.03, 0.2),  # rad, orientation error allowed before descending
    "stall_speed": (0.0003, 0.0001, 0.001),  # m per step of eef z counted as not moving
    "stall_steps": (10, 4, 30),  # consecutive still steps that count as a stall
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
        self.turn = 0.0
        self.active = False  # orientation control on (only once a turn was chosen)
        self.target_R = None
        self.prev_z = None
        self.still = 0
        self.seen_phase = "reach"
        self.retries = 0
        self.reach_steps = 0

    # ---- orientation -------------------------------------------------------------------------
    def set_turn(self, angle):
        self.turn = angle
        self.active = True
        self.target_R = yaw_matrix(angle) @ self.R0

    def choose_turn(self, a, b, quat):
        self.R0 = quat_to_matrix(quat)
        d = (b - a)[:2]
        if np.linalg.norm(d) > P["turn_distance"]:
            return
        axis = np.asarray(finger_axis(gripper_yaw(quat)), dtype=float)[:2]
        n = np.linalg.norm(axis)
        if n < 1e-6:
            return
        axis = axis / n
        perp = np.array([-axis[1], axis[0]])
        if abs(float(d @ axis)) > abs(float(d @ perp)):
            # cubeB lies along the closing direction: a finger would land on it.
            self.set_turn(np.pi / 2)

    def rot(self, quat):
        if not self.active or self.target_R is None or quat is None:
            return np.zeros(3)
        r = np.asarray(orientation_action(quat, self.target_R, P["rot_gain"], limit=0.6), dtype=float)
        return r[:3]

    def rot_error(self, quat):
        if not self.active or self.target_R is None or quat is None:
            return 0.0
        R = quat_to_matrix(quat)
        return float(np.linalg.norm(rotation_vector(self.target_R @ R.T)))

    # ---- actions -----------------------------------------------------------------------------
    def move(self, eef, target, gripper, quat, turn=True):
        raw = np.zeros(7)
        raw[:3] = np.clip(P["gain"] * (np.asarray(target) - eef), -1.0, 1.0)
        raw[6] = gripper
        alpha = P["smoothing"]
        action = alpha * raw + (1 - alpha) * self.last
        action[3:6] = 0.0
        action[6] = gripper
        self.last = action.copy()
        if turn:
            action[3:6] = self.rot(quat)
        return list(action)

    def hold(self, gripper, quat=None):
        self.last = np.zeros(7)
        self.last[6] = gripper
        action = self.last.copy()
        action[3:6] = self.rot(quat)
        return list(action)

    def get_action(self, f):
        eef = np.asarray(f["eef_pos"], dtype=float)
        quat = f.get("eef_quat")
        quat = None if quat is None else np.asarray(quat, dtype=float)
        if self.phase != self.seen_phase:
            self.seen_phase = self.phase
            self.still = 0
        if self.prev_z is not None and abs(eef[2] - self.prev_z) < P["stall_speed"]:
            self.still += 1
        else:
            self.still = 0
        self.prev_z = eef[2]
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0, quat)
        a, b = np.asarray(f["cubeA_pos"], dtype=float), np.asarray(f["cubeB_pos"], dtype=float)
        if self.R0 is None and quat is not None:
            self.choose_turn(a, b, quat)
        if self.phase == "reach":
            self.reach_steps += 1
            target = a + np.array([0.0, 0.0, P["hover_height"]])
            turn_ok = eef[2] > a[2] + 0.04  # do not twist with the fingers near the cubes
            rot_ok = self.rot_error(quat) < P["rot_tolerance"] or self.reach_steps > 200
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"] and abs(target[2] - eef[2]) < 0.01 and rot_ok:
                self.phase = "descend"
            return self.move(eef, target, -1.0, quat, turn_ok)
        if self.phase == "descend":
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            if abs(target[2] - eef[2]) < 0.004:
                self.phase, self.timer = "grasp", 0
            elif self.still > P["stall_steps"]:
                if eef[2] - target[2] < 0.012:
                    self.phase, self.timer = "grasp", 0  # close enough: take it from here
                elif self.retries < 2 and self.R0 is not None:
                    # a finger rests on something (cubeB): back up and try the other finger axis
                    self.retries += 1
                    self.set_turn(0.0 if self.turn != 0.0 else np.pi / 2)
                    self.phase = "reach"
                    self.reach_steps = 0
                    up = a + np.array([0.0, 0.0, P["hover_height"]])
                    return self.move(eef, up, -1.0, quat, False)
            return self.move(eef, target, -1.0, quat)
        if self.phase == "grasp":
            self.timer += 1
            if self.timer > P["grasp_steps"]:
                self.phase = "lift"
            return self.hold(1.0, quat)
        if self.phase == "lift":
            if eef[2] > P["carry_height"] - 0.01:
                self.phase = "carry"
            return self.move(eef, np.array([eef[0], eef[1], P["carry_height"]]), 1.0, quat)
        if self.phase == "carry":
            target = np.array([b[0], b[1], P["carry_height"]])
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]:
                self.phase = "place"
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array([b[0], b[1], b[2] + HALF_B + HALF_A + P["place_clearance"]])
            return self.move(eef, target, 1.0, quat)
        if self.phase == "place":
            arrived = abs(self.place_target[2] - eef[2]) < 0.004
            resting = self.still > P["stall_steps"] and eef[2] - self.place_target[2] < 0.025
            if arrived or resting:
                self.phase, self.timer = "release", 0
            return self.move(eef, self.place_target, 1.0, quat)
        if self.phase == "release":
            self.timer += 1
            if self.timer > P["release_steps"]:
                self.phase = "retract"
            return self.hold(-1.0, quat)
        if self.phase == "retract":
            target = self.place_target + np.array([0.0, 0.0, P["retract_height"]])
            if eef[2] > target[2] - 0.01:
                self.phase = "done"
            return self.move(eef, target, -1.0, quat)
        return self.hold(-1.0, quat)
