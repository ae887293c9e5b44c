"""First attempt for the door task, written from the system prompt alone: there is no parent
program and no episode feedback behind it (nothing has been run yet).

Approach
--------
Vision (first few frames only, then locked):
  * Brass pixels (OpenCV HSV hue about 17) in the image's left region are back-projected and
    kept inside a world box around the handle (the door face at y < -0.31 and the robot's
    olive pedestal fall outside it). The free end of the lever is the low-x percentile of the
    points; `handle_pos` is 2.5 cm in from it, its y comes from a line fitted to the lever's
    points (which also gives the lever's, i.e. the door's, yaw), its z is the stated 1.075 m.
  * Estimates from several frames are combined by a median and then frozen, so the arm cannot
    occlude the handle later and no rendering time is spent after the first frames. Estimates
    far from the stated ranges are rejected; with none left the nominal handle is used.

Controller (all motion as proportional OSC deltas towards moving pose targets):
  1. reorient: turn the hand from pointing down to pointing into the door (along -n, the
     door's outward normal), fingers closing vertically, at a stand-off 15 cm in front of the
     lever, so the swinging fingers stay clear of it.
  2. approach / insert: come in along -n so the open fingers pass above and below the lever,
     the grip point just past the lever's centre line; close the gripper.
  3. check the grasp with gripper_qpos[0] (about 0.41 on the 3 cm lever, 0.52 on nothing);
     on a miss, open, back off and retry with the height shifted up, then down.
  4. turn: roll the hand about the hub's axis (the door normal through the hub, 12.5 cm from
     the grasp along the lever) so the lever's free end goes down by about 80 degrees (the latch
     needs 70); the grip point follows the arc about the hub. The target advances only while
     the hand keeps up with it, and the measured roll must pass the unlock angle.
  5. pull: keeping the lever turned, swing the whole grasp pose about the door's vertical hinge
     axis (estimated from the handle: 31 cm along the lever and 9 cm behind it) towards +y,
     up to 0.40 rad; the door angle is estimated from the hand's angle about the hinge and the
     command is extended if the door lags, with extra lever turn if the door does not move.
  The controller never declares "done"; it holds the open door until the episode ends.
"""
import math

import numpy as np

from evo_aor.vision import (
    blob_points,
    down_orientation,
    finger_axis,
    hsv_mask,
    orientation_action,
    position_action,
    quat_to_matrix,
    rotation_vector,
    wrap_angle,
)

STRATEGY = ("front grasp of the lever with the hand pointing into the door, roll it about the hub "
            "to turn the lever 80 degrees down, then swing the grasp along the door's arc about the hinge")

PARAMS = {
    # --- vision ---
    "hue_low": (6.0, 0.0, 14.0),
    "hue_high": (26.0, 18.0, 34.0),
    "sat_low": (70.0, 30.0, 140.0),
    "val_low": (45.0, 20.0, 110.0),
    "vision_frames": (3.0, 1.0, 6.0),
    "vision_max_frames": (8.0, 2.0, 20.0),
    "free_end_percentile": (2.0, 0.0, 10.0),
    "handle_y_bias": (0.005, -0.01, 0.02),
    "handle_z": (1.075, 1.055, 1.095),
    "yaw_trust": (1.0, 0.0, 1.0),
    # --- door geometry relative to handle_pos ---
    "hub_offset": (0.125, 0.10, 0.15),
    "hinge_along": (0.31, 0.26, 0.36),
    "hinge_back": (0.09, 0.05, 0.13),
    # --- approach and grasp ---
    "stage_standoff": (0.15, 0.10, 0.22),
    "pre_standoff": (0.06, 0.03, 0.10),
    "grasp_depth": (0.012, -0.01, 0.035),
    "grasp_dz": (0.0, -0.015, 0.015),
    "approach_gain": (12.0, 4.0, 20.0),
    "insert_limit": (0.4, 0.15, 1.0),
    "ori_gain": (1.0, 0.3, 2.0),
    "ori_limit": (0.8, 0.2, 1.0),
    "close_steps": (18.0, 12.0, 30.0),
    "grasp_q_min": (0.12, 0.0, 0.3),
    "grasp_q_max": (0.49, 0.44, 0.52),
    "max_attempts": (3.0, 1.0, 4.0),
    "retry_dz": (0.012, 0.0, 0.025),
    # --- turning the lever ---
    "manip_gain": (20.0, 8.0, 30.0),
    "manip_limit": (0.8, 0.3, 1.0),
    "max_lag": (0.03, 0.015, 0.06),
    "turn_rate": (0.03, 0.01, 0.06),
    "turn_angle": (1.40, 1.25, 1.57),
    "turn_max": (1.55, 1.35, 1.70),
    "turn_unlock": (1.25, 1.15, 1.45),
    "turn_settle": (25.0, 5.0, 60.0),
    # --- pulling the door open ---
    "pull_rate": (0.006, 0.002, 0.015),
    "pull_angle": (0.40, 0.32, 0.45),
    "pull_max": (0.48, 0.40, 0.60),
    "open_goal": (0.34, 0.30, 0.40),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

NOMINAL_X = -0.14
NOMINAL_Y = -0.25
Z_AXIS = np.array([0.0, 0.0, 1.0])


def rot_about(axis, angle):
    """Rotation matrix by `angle` radians about `axis` (Rodrigues)."""
    a = np.asarray(axis, dtype=float).reshape(3)
    nrm = float(np.linalg.norm(a))
    if nrm < 1e-9:
        return np.eye(3)
    a = a / nrm
    k = np.array([[0.0, -a[2], a[1]],
                  [a[2], 0.0, -a[0]],
                  [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def ori_error(quat, target_R):
    """Angle (rad) between the hand's orientation and target_R."""
    cur = quat_to_matrix(quat)
    return float(np.linalg.norm(rotation_vector(np.asarray(target_R) @ cur.T)))


class Vision:
    camera = None
    estimates = None
    locked = None
    frames = 0

    def reset(self, camera):
        self.camera = camera
        self.estimates = []
        self.locked = None
        self.frames = 0

    def detect(self, rgb, depth, cam):
        lower = (int(P["hue_low"]), int(P["sat_low"]), int(P["val_low"]))
        upper = (int(P["hue_high"]), 255, 255)
        mask = np.asarray(hsv_mask(rgb, lower, upper), dtype=bool).copy()
        roi = np.zeros_like(mask)
        roi[60:185, 0:100] = True
        mask &= roi
        if int(mask.sum()) < 10:
            return None
        pts = blob_points(cam, mask, depth,
                          low=(-0.32, -0.31, 1.02), high=(0.07, -0.19, 1.14),
                          min_points=12)
        if pts is None:
            return None
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if len(pts) < 12:
            return None
        x = pts[:, 0]
        x_free = float(np.percentile(x, P["free_end_percentile"]))
        lever = pts[(x < x_free + 0.10) & (pts[:, 1] > -0.29)]
        psi = 0.0
        line = None
        if len(lever) >= 10 and float(lever[:, 0].max() - lever[:, 0].min()) > 0.04:
            b, a = np.polyfit(lever[:, 0], lever[:, 1], 1)
            psi = float(np.clip(math.atan(float(b)), -0.2, 0.2)) * P["yaw_trust"]
            line = (float(a), float(b))
        hx = x_free + 0.025 * math.cos(psi)
        if line is not None:
            hy = line[0] + line[1] * hx
        elif len(lever) > 0:
            hy = float(np.median(lever[:, 1]))
        else:
            hy = float(np.median(pts[:, 1]))
        hy -= P["handle_y_bias"]
        if abs(hx - NOMINAL_X) > 0.06 or abs(hy - NOMINAL_Y) > 0.05:
            return None
        return (hx, hy, psi)

    def __call__(self, obs):
        if self.estimates is None:
            self.estimates = []
        cam = self.camera if self.camera is not None else obs.camera
        if self.locked is None:
            est = None
            try:
                est = self.detect(obs.rgb, obs.depth, cam)
            except Exception:
                est = None
            self.frames += 1
            if est is not None:
                self.estimates.append(est)
            need = max(1, int(round(P["vision_frames"])))
            if len(self.estimates) >= need or self.frames >= int(round(P["vision_max_frames"])):
                if self.estimates:
                    med = np.median(np.array(self.estimates, dtype=float), axis=0)
                    self.locked = (float(med[0]), float(med[1]), float(med[2]), True)
                else:
                    self.locked = (NOMINAL_X, NOMINAL_Y, 0.0, False)
        if self.locked is None:
            hx, hy, psi, det, ready = NOMINAL_X, NOMINAL_Y, 0.0, False, False
        else:
            hx, hy, psi, det = self.locked
            ready = True
        return {
            "handle_pos": np.array([hx, hy, P["handle_z"]], dtype=float),
            "handle_detected": bool(det),
            "handle_yaw": float(psi),
            "vision_locked": bool(ready),
            "eef_pos": np.asarray(obs.eef_pos, dtype=float),
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": obs.step,
        }


class Controller:
    phase = "observe"
    t = 0
    grip = -1.0

    def reset(self):
        self.phase = "observe"
        self.t = 0
        self.grip = -1.0
        self.attempt = 0
        self.dz = 0.0
        self.alpha = 0.0
        self.beta = 0.0
        self.turn_ok = 0
        self.turn_wait = 0
        self.pull_wait = 0
        self.lost = 0
        self.p_grasp = None
        self.R_grasp = None
        self.pull_ref = None
        self.hold_pos = None
        self.h = np.array([NOMINAL_X, NOMINAL_Y, P["handle_z"]])
        self.u = np.array([1.0, 0.0, 0.0])
        self.n = np.array([0.0, 1.0, 0.0])
        self.hub = self.h + P["hub_offset"] * self.u
        self.hinge = self.h - P["hinge_along"] * self.u - P["hinge_back"] * self.n
        self.R_front = np.eye(3)

    def go(self, name):
        self.phase = name
        self.t = 0

    # ----- geometry -----
    def plan(self, f, quat):
        h = np.asarray(f["handle_pos"], dtype=float).reshape(3)
        psi = float(f.get("handle_yaw", 0.0))
        u = np.array([math.cos(psi), math.sin(psi), 0.0])      # along the lever, towards the hub
        n = np.array([-math.sin(psi), math.cos(psi), 0.0])     # door's outward normal (about +y)
        self.h, self.u, self.n = h, u, n
        self.hub = h + P["hub_offset"] * u
        self.hinge = h - P["hinge_along"] * u - P["hinge_back"] * n
        cur = quat_to_matrix(quat)
        tilt = rot_about(u, -math.pi / 2.0)                   # maps the down approach (-z) onto -n
        best_R, best_cost = None, 1e9
        for k in range(4):
            yaw = wrap_angle(psi + k * math.pi / 2.0)
            fa = np.asarray(finger_axis(yaw), dtype=float).reshape(-1)[:2]
            align = abs(fa[0] * n[0] + fa[1] * n[1]) / (float(np.linalg.norm(fa)) + 1e-9)
            R = tilt @ np.asarray(down_orientation(yaw), dtype=float)
            cost = float(np.linalg.norm(rotation_vector(R @ cur.T)))
            if align < 0.9:
                cost += 10.0
            if cost < best_cost:
                best_R, best_cost = R, cost
        self.R_front = best_R

    def pose(self, alpha, beta):
        """Grasp pose after turning the lever by alpha (free end down) and the door by beta."""
        Rn = rot_about(self.n, -alpha)
        Rz = rot_about(Z_AXIS, beta)
        hub = np.array([self.hub[0], self.hub[1], P["handle_z"]])
        p_turn = hub + Rn @ (self.p_grasp - hub)
        p = self.hinge + Rz @ (p_turn - self.hinge)
        R = Rz @ Rn @ self.R_grasp
        return p, R

    def turned(self, quat):
        cur = quat_to_matrix(quat)
        rv = rotation_vector(cur @ self.R_grasp.T)
        return -float(np.dot(rv, self.n))

    def door_angle(self, eef):
        v0 = self.pull_ref[:2] - self.hinge[:2]
        v = eef[:2] - self.hinge[:2]
        cross = v0[0] * v[1] - v0[1] * v[0]
        dot = v0[0] * v[0] + v0[1] * v[1]
        return math.atan2(cross, dot)

    def move(self, eef, quat, target, target_R, gain, limit):
        a = np.asarray(position_action(eef, target, gain, limit), dtype=float).reshape(3)
        r = np.asarray(orientation_action(quat, target_R, P["ori_gain"], P["ori_limit"]),
                       dtype=float).reshape(3)
        return [float(a[0]), float(a[1]), float(a[2]),
                float(r[0]), float(r[1]), float(r[2]), float(self.grip)]

    # ----- main -----
    def get_action(self, features):
        try:
            return self.step(features)
        except Exception:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self.grip)]

    def step(self, f):
        eef = np.asarray(f["eef_pos"], dtype=float).reshape(3)
        quat = np.asarray(f["eef_quat"], dtype=float).reshape(4)
        gq = np.asarray(f.get("gripper_qpos", [0.0]), dtype=float).reshape(-1)
        q0 = float(gq[0]) if gq.size else 0.0
        self.t += 1
        for _ in range(4):
            act = self.run_phase(f, eef, quat, q0)
            if act is not None:
                return act
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self.grip)]

    def run_phase(self, f, eef, quat, q0):
        n = self.n
        lift = Z_AXIS * (P["grasp_dz"] + self.dz)
        stage = self.h + n * P["stage_standoff"] + lift
        pre = self.h + n * P["pre_standoff"] + lift
        grasp = self.h - n * P["grasp_depth"] + lift
        max_attempts = max(1, int(round(P["max_attempts"])))

        if self.phase == "observe":
            self.grip = -1.0
            if not f.get("vision_locked", False) and self.t < 30:
                return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
            self.plan(f, quat)
            self.go("reorient")
            return None

        if self.phase == "reorient":
            self.grip = -1.0
            err = float(np.linalg.norm(stage - eef))
            oe = ori_error(quat, self.R_front)
            if (err < 0.02 and oe < 0.10) or self.t > 110:
                self.go("approach")
                return None
            return self.move(eef, quat, stage, self.R_front, P["approach_gain"], 1.0)

        if self.phase == "approach":
            self.grip = -1.0
            err = float(np.linalg.norm(pre - eef))
            oe = ori_error(quat, self.R_front)
            if (err < 0.01 and oe < 0.06) or self.t > 50:
                self.go("insert")
                return None
            return self.move(eef, quat, pre, self.R_front, P["approach_gain"], 1.0)

        if self.phase == "insert":
            self.grip = -1.0
            err = float(np.linalg.norm(grasp - eef))
            if err < 0.006 or self.t > 45:
                self.go("close")
                return None
            return self.move(eef, quat, grasp, self.R_front, P["approach_gain"], P["insert_limit"])

        if self.phase == "close":
            self.grip = 1.0
            if self.t >= int(round(P["close_steps"])):
                held = P["grasp_q_min"] < q0 < P["grasp_q_max"]
                if held or self.attempt + 1 >= max_attempts:
                    self.p_grasp = eef.copy()
                    self.R_grasp = quat_to_matrix(quat)
                    self.alpha = 0.0
                    self.turn_ok = 0
                    self.turn_wait = 0
                    self.lost = 0
                    self.go("turn")
                    return None
                self.attempt += 1
                self.dz = P["retry_dz"] if self.attempt % 2 == 1 else -P["retry_dz"]
                self.hold_pos = eef.copy()
                self.go("retreat")
                return None
            return self.move(eef, quat, grasp, self.R_front, P["approach_gain"], P["insert_limit"])

        if self.phase == "retreat":
            self.grip = -1.0
            if self.t <= 8 and self.hold_pos is not None:
                return self.move(eef, quat, self.hold_pos, self.R_front, P["approach_gain"], 0.5)
            err = float(np.linalg.norm(pre - eef))
            if (err < 0.015 and self.t > 10) or self.t > 50:
                self.go("approach")
                return None
            return self.move(eef, quat, pre, self.R_front, P["approach_gain"], 0.6)

        if self.phase == "turn":
            self.grip = 1.0
            p_t, R_t = self.pose(self.alpha, 0.0)
            lag = float(np.linalg.norm(p_t - eef))
            a_act = self.turned(quat)
            if q0 > P["grasp_q_max"] + 0.02:
                self.lost += 1
            else:
                self.lost = 0
            if self.lost >= 4 and self.attempt + 1 < max_attempts:
                self.attempt += 1
                self.dz = 0.0
                self.hold_pos = eef.copy()
                self.go("recover")
                return None
            if self.alpha < P["turn_angle"]:
                if lag < P["max_lag"]:
                    self.alpha = min(self.alpha + P["turn_rate"], P["turn_angle"])
            else:
                self.turn_wait += 1
                if a_act >= P["turn_unlock"]:
                    self.turn_ok += 1
                else:
                    self.alpha = min(self.alpha + 0.004, P["turn_max"])
                if self.turn_ok >= 3 or self.turn_wait > P["turn_settle"]:
                    self.pull_ref = eef.copy()
                    self.beta = 0.0
                    self.pull_wait = 0
                    self.go("pull")
                    return None
            p_t, R_t = self.pose(self.alpha, 0.0)
            return self.move(eef, quat, p_t, R_t, P["manip_gain"], P["manip_limit"])

        if self.phase == "pull":
            self.grip = 1.0
            p_t, R_t = self.pose(self.alpha, self.beta)
            lag = float(np.linalg.norm(p_t - eef))
            b_est = self.door_angle(eef)
            if self.beta < P["pull_angle"]:
                if lag < P["max_lag"]:
                    self.beta = min(self.beta + P["pull_rate"], P["pull_angle"])
            else:
                self.pull_wait += 1
                if self.pull_wait > 20 and b_est < P["open_goal"] and lag < P["max_lag"]:
                    self.beta = min(self.beta + 0.5 * P["pull_rate"], P["pull_max"])
            if lag >= 0.9 * P["max_lag"] and b_est < 0.03:
                # the door is not following: the latch may still hold, turn the lever further
                self.alpha = min(self.alpha + 0.003, P["turn_max"])
            p_t, R_t = self.pose(self.alpha, self.beta)
            return self.move(eef, quat, p_t, R_t, P["manip_gain"], P["manip_limit"])

        if self.phase == "recover":
            self.grip = -1.0
            if self.t <= 8 and self.hold_pos is not None:
                return self.move(eef, quat, self.hold_pos, quat_to_matrix(quat),
                                 P["approach_gain"], 0.5)
            back = (self.hold_pos if self.hold_pos is not None else eef) + n * 0.10
            err = float(np.linalg.norm(back - eef))
            if err < 0.02 or self.t > 40:
                self.alpha = 0.0
                self.beta = 0.0
                self.go("reorient")
                return None
            return self.move(eef, quat, back, quat_to_matrix(quat), P["approach_gain"], 0.6)

        # unknown phase: hold still
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self.grip)]
