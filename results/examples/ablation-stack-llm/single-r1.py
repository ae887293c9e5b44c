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
    blob_points,
    down_orientation,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    locate_box,
    orientation_action,
    param_values,
    quat_to_matrix,
    red_mask,
    rotation_vector,
    wrap_angle,
)

STRATEGY = "Yaw-chosen centred top-down place with height-banded cube detection, floored speeds, stall exits, a settled-finger grasp, funnel approaches onto cubeA and cubeB, a sideways-closing lift, a two-speed descent, and fingers that start closing as soon as their tips pass below cubeA's top face."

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
    "rot_gain": (0.5, 0.2, 1.5),  # orientation action per (0.5 rad) of yaw error
    "rot_tolerance": (0.05, 0.02, 0.15),  # rad, orientation error allowed before descending
    "turn_penalty": (0.2, 0.0, 1.0),  # weight of the turn size when choosing the grasp yaw
    "min_z_speed": (0.3, 0.0, 0.8),  # floor on the vertical action while descending / placing
    "stall_steps": (6, 3, 15),  # steps without 1 mm of downward progress that count as a stall
    "lift_clear": (0.02, 0.01, 0.06),  # m, cubeA's bottom above cubeB's top before carrying sideways
    "grasp_min_steps": (4, 3, 15),  # steps of closing before a settled gripper may end the grasp
    "grasp_settle": (0.004, 0.001, 0.015),  # rad, finger-angle change over 2 steps that counts as settled
    "min_xy_speed": (0.3, 0.0, 0.6),  # floor on the sideways action norm in reach / carry (0 = parent)
    "preclose_height": (0.015, 0.0, 0.025),  # m above the grasp height where the fingers start closing (0 = parent)
    "funnel_slope": (0.5, 0.2, 2.0),  # m of carry height above the place height per m of x-y distance to cubeB (capped at lift_clear)
    "reach_funnel_slope": (4.0, 3.0, 10.0),  # m of reach height above the pre-close height per m of x-y distance to cubeA (capped at hover_height)
    "lift_side_margin": (0.015, 0.005, 0.05),  # m added to the cubes' summed circumradii: how near cubeB the lift may move sideways
    "lift_side_rise": (0.01, 0.0, 0.03),  # m the eef must have risen from the grasp before the lift moves sideways
    "fast_descend_speed": (0.55, 0.3, 0.8),  # floor on the downward action in descend while well above the pre-close height (0.3 = parent)
    "fast_descend_margin": (0.005, 0.0, 0.02),  # m above the pre-close height below which descend falls back to min_z_speed
    "close_depth": (0.004, 0.0, 0.015),  # m the open fingertips must be below cubeA's top face before the fingers start closing
}
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025
FINGER_DROP = 0.009  # m, the fingertips below obs.eef_pos with the gripper open


def locate(camera, mask, depth, half_size):
    """Centre of a cube from the largest blob of mask pixels inside the cube's height band (so a bigger
    same-coloured blob higher up, like the UR5e's green links, cannot hide it): median top-face x-y,
    top height minus the half-size. Falls back to the plain largest blob if the banded search fails."""
    points = None
    try:
        points = blob_points(
            camera,
            mask,
            depth,
            low=np.array([-np.inf, -np.inf, TABLE_Z + 0.003]),
            high=np.array([np.inf, np.inf, TABLE_Z + 2 * half_size + 0.01]),
            min_points=10,
        )
    except Exception:
        points = None
    if points is None or len(points) < 10:
        blob = largest_component(mask)
        if blob is None:
            return None
        points = backproject_mask(camera, blob, depth)
        if points is None:
            return None
        points = points[points[:, 2] < TABLE_Z + 2 * half_size + 0.01]  # cubes only, not the arm
        if len(points) < 10:
            return None
    points = np.asarray(points, dtype=float)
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
        self.yaw_a = None

    def __call__(self, obs):
        # Look only while the hand is high or far: near the cubes the fingers hide them.
        near = self.cube_a is not None and np.linalg.norm(obs.eef_pos[:2] - self.cube_a[:2]) < 0.08
        look = obs.step < 3 or (not near and obs.eef_pos[2] > TABLE_Z + 0.12 and obs.step % 10 == 0)
        if look:
            rgb, depth = obs.frame()
            a = locate(self.camera, red_mask(rgb), depth, HALF_A)
            if a is not None and obs.gripper_qpos[0] < 0.3:  # not while holding it
                self.cube_a = a
                try:
                    box = locate_box(self.camera, red_mask(rgb), depth, HALF_A, TABLE_Z + 0.005, TABLE_Z + 2 * HALF_A + 0.01)
                except Exception:
                    box = None
                if box is not None:
                    self.yaw_a = float(box[1])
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
            "cubeA_yaw": self.yaw_a,
            "eef_pos": obs.eef_pos,
            "eef_quat": obs.eef_quat,
            "gripper_q": float(obs.gripper_qpos[0]),
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.grasp_R = None
        self.features = {}
        self.z_hist = []
        self.q_hist = []
        self.preclosed = False
        self.lift_z0 = None

    def choose_grasp(self, f, a, b):
        """Down orientation aligned with cubeA's faces whose closing axis is most perpendicular to A->B."""
        quat = f.get("eef_quat")
        now = float(gripper_yaw(quat)) if quat is not None else 0.0
        base = f.get("cubeA_yaw")
        if base is None:
            base = now
        d = np.asarray(b[:2], dtype=float) - np.asarray(a[:2], dtype=float)
        dist = float(np.linalg.norm(d))
        d = d / dist if dist > 1e-6 else np.zeros(2)
        best, best_score = now, None
        for k in range(4):
            yaw = float(wrap_angle(base + k * np.pi / 2))
            axis = np.asarray(finger_axis(yaw), dtype=float)[:2]
            score = abs(float(np.dot(axis, d))) + P["turn_penalty"] * abs(float(wrap_angle(yaw - now))) / np.pi
            if best_score is None or score < best_score:
                best, best_score = yaw, score
        return down_orientation(best)

    def rot_action(self):
        quat = self.features.get("eef_quat")
        if self.grasp_R is None or quat is None:
            return np.zeros(3)
        return np.asarray(orientation_action(quat, self.grasp_R, P["rot_gain"]), dtype=float)[:3]

    def rot_error(self):
        quat = self.features.get("eef_quat")
        if self.grasp_R is None or quat is None:
            return 0.0
        R = quat_to_matrix(quat)
        return float(np.linalg.norm(rotation_vector(self.grasp_R @ R.T)))

    def stalled(self, z, limit_z):
        """True once the eef, within limit_z, has not gone 1 mm lower over the last stall_steps steps."""
        self.z_hist.append(float(z))
        n = max(1, int(round(P["stall_steps"])))
        if len(self.z_hist) <= n or z > limit_z:
            return False
        return self.z_hist[-1 - n] - float(z) < 0.001

    def move(self, eef, target, gripper, min_z_speed=0.0, min_xy_speed=0.0):
        raw = np.zeros(7)
        err = np.asarray(target, dtype=float) - eef
        raw[:3] = np.clip(P["gain"] * err, -1.0, 1.0)
        # floor the sideways speed until well inside the alignment tolerance (no slow exponential tail)
        xy_err = float(np.linalg.norm(err[:2]))
        xy_act = float(np.linalg.norm(raw[:2]))
        if min_xy_speed > 0.0 and xy_err > 0.5 * P["xy_tolerance"] and 1e-9 < xy_act < min_xy_speed:
            raw[:2] = raw[:2] * (min_xy_speed / xy_act)
        if min_z_speed > 0.0 and abs(err[2]) > 0.004 and abs(raw[2]) < min_z_speed:
            raw[2] = float(np.sign(err[2])) * min_z_speed
        raw[3:6] = self.rot_action()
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
        self.features = f
        eef = np.asarray(f["eef_pos"])
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"])
        if self.grasp_R is None:
            self.grasp_R = self.choose_grasp(f, a, b)
        if self.phase == "reach":
            xy_err = float(np.linalg.norm((a - eef)[:2]))
            # sink along a cone onto cubeA while closing in, but only once the yaw is set (a turning finger
            # must not sweep low past cubeB): the hover height when far, the pre-close height when aligned
            rise = P["hover_height"]
            if self.rot_error() < 2 * P["rot_tolerance"]:
                rise = min(
                    P["hover_height"],
                    P["grasp_z_offset"]
                    + P["preclose_height"]
                    + P["reach_funnel_slope"] * max(0.0, xy_err - P["xy_tolerance"]),
                )
            target = a + np.array([0.0, 0.0, rise])
            if (
                xy_err < P["xy_tolerance"]
                and eef[2] < a[2] + P["hover_height"] + 0.01
                and self.rot_error() < P["rot_tolerance"]
            ):
                self.phase = "descend"
                self.z_hist = []
            return self.move(eef, target, -1.0, 0.0, P["min_xy_speed"])
        if self.phase == "descend":
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            # start closing over the last stretch of the descent once aligned: the pads are still far wider
            # than cubeA when the hand arrives, and the grasp settles a few steps sooner (latched once begun)
            # also start as soon as the open fingertips are below cubeA's top face: the pads then straddle it
            # (10.8 cm apart around 4 cm) and need ~9 steps to narrow to its width, more than the rest of the descent
            tips_below_top = eef[2] - FINGER_DROP < a[2] + HALF_A - P["close_depth"]
            if (
                P["preclose_height"] > 0.0
                and (eef[2] - target[2] < P["preclose_height"] or tips_below_top)
                and np.linalg.norm((target - eef)[:2]) < 2 * P["xy_tolerance"]
            ):
                self.preclosed = True
            grip = 1.0 if self.preclosed else -1.0
            if abs(target[2] - eef[2]) < 0.004 or self.stalled(eef[2], target[2] + 0.015):
                self.phase, self.timer = "grasp", 0
                self.q_hist = []
            z_floor = P["min_z_speed"]
            if eef[2] - target[2] > P["preclose_height"] + P["fast_descend_margin"]:
                # fingers open and aligned, still above the pre-close band: drop fast, no gain-limited crawl
                z_floor = max(z_floor, P["fast_descend_speed"])
            return self.move(eef, target, grip, z_floor)
        if self.phase == "grasp":
            self.timer += 1
            q = f.get("gripper_q")
            if q is not None:
                self.q_hist.append(float(q))
            # the fingers have stopped on cubeA: past mid-travel and no longer moving
            settled = (
                len(self.q_hist) >= 3
                and self.q_hist[-1] > 0.25
                and abs(self.q_hist[-1] - self.q_hist[-3]) < P["grasp_settle"]
            )
            if self.timer > P["grasp_steps"] or (self.timer >= P["grasp_min_steps"] and settled):
                self.phase = "lift"
                self.lift_z0 = float(eef[2])
            return self.hold(1.0)
        if self.phase == "lift":
            # carry sideways as soon as cubeA's bottom clears cubeB's top; carry keeps rising meanwhile
            clear_z = TABLE_Z + 2 * HALF_B + HALF_A + P["grasp_z_offset"] + P["lift_clear"]
            if eef[2] > min(clear_z, P["carry_height"] - 0.01):
                self.phase = "carry"
            # while rising, also close in on cubeB sideways, but never nearer than a ring whose radius (the two
            # cubes' circumradii plus a margin) keeps cubeA's footprint off cubeB's whatever their yaws; no
            # sideways move until cubeA is off the table, so it is not dragged
            target = np.array([eef[0], eef[1], P["carry_height"]])
            z0 = self.lift_z0 if self.lift_z0 is not None else float(a[2] + P["grasp_z_offset"])
            d = np.asarray(eef[:2], dtype=float) - np.asarray(b[:2], dtype=float)
            dist = float(np.linalg.norm(d))
            safe_r = float(np.sqrt(2.0)) * (HALF_A + HALF_B) + P["lift_side_margin"]
            if eef[2] > z0 + P["lift_side_rise"] and dist > safe_r:
                target[:2] = np.asarray(b[:2], dtype=float) + d / dist * safe_r
            return self.move(eef, target, 1.0)
        if self.phase == "carry":
            # cubeA's centre rests half its size above cubeB's top face.
            place_z = b[2] + HALF_B + HALF_A + P["place_clearance"]
            xy_err = float(np.linalg.norm(b[:2] - eef[:2]))
            # sink along a funnel while closing in: lift_clear of margin when far, the place height when aligned
            # (never below it, so cubeA's bottom stays above cubeB's top face and cannot catch its side)
            rise = min(P["lift_clear"], P["funnel_slope"] * max(0.0, xy_err - P["xy_tolerance"]))
            target = np.array([b[0], b[1], min(P["carry_height"], place_z + rise)])
            if xy_err < P["xy_tolerance"]:
                self.phase = "place"
                self.z_hist = []
                self.place_target = np.array([b[0], b[1], place_z])
            return self.move(eef, target, 1.0, 0.0, P["min_xy_speed"])
        if self.phase == "place":
            if abs(self.place_target[2] - eef[2]) < 0.004 or self.stalled(eef[2], self.place_target[2] + 0.015):
                self.phase, self.timer = "release", 0
            return self.move(eef, self.place_target, 1.0, P["min_z_speed"])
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
