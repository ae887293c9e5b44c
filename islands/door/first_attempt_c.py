"""First attempt, written from the system prompt alone (no parent program, no episode feedback).

Approach: locate the brass lever in the first few frames (HSV mask plus depth back-projection;
free end from the smallest x, centre line and height from its top face, door yaw from the top
face's slope), grasp it top-down near its free end with the fingers closing across the lever
(perpendicular to the door), then move the hand as if rigidly fixed to the lever: rotate the
grasp about the hub axis so the free end goes down ~1.45 rad (unlatching), and finally swing the
whole grasp about the door's hinge to pull the door open ~0.38 rad while keeping the handle turned.
"""
import math

import cv2
import numpy as np

from evo_aor.vision import (
    blob_points,
    down_orientation,
    finger_axis,
    gripper_yaw,
    orientation_action,
    position_action,
    quat_to_matrix,
    rotation_vector,
    top_face,
    wrap_angle,
)

STRATEGY = ("top-down grasp across the lever near its free end, rotate the grasp rigidly about the hub "
            "to push the handle down past the latch, then swing it about the hinge to pull the door open")

PARAMS = {
    # approach / grasp geometry (relative to the detected handle point, door frame u/n/z)
    "approach_h": (0.11, 0.07, 0.18),       # eef height above the handle before descending
    "grasp_dx": (0.01, -0.02, 0.05),        # along the lever, towards the hub
    "grasp_dy": (0.008, -0.01, 0.02),       # along the door normal (away from the door)
    "close_dy": (0.0, -0.012, 0.015),       # normal offset held while the fingers close
    "grasp_dz": (-0.025, -0.05, 0.0),       # eef height relative to the lever centre line
    # motion gains
    "pos_gain": (25.0, 8.0, 50.0),
    "turn_gain": (35.0, 10.0, 60.0),
    "rot_gain": (1.2, 0.3, 3.0),
    "approach_limit": (1.0, 0.3, 1.0),
    "descend_limit": (0.5, 0.15, 1.0),
    # gripper
    "close_steps": (14, 8, 25),
    "miss_qpos": (0.47, 0.43, 0.51),
    # door / handle kinematics
    "hub_r": (0.125, 0.10, 0.15),           # handle point to hub axis, along the lever
    "hinge_d": (0.43, 0.38, 0.48),          # hub axis to hinge axis, along the door
    "hub_n": (0.10, 0.06, 0.13),            # lever centre in front of the door mid-plane
    "turn_max": (1.45, 1.2, 1.65),          # commanded handle turn (rad)
    "turn_rate": (0.03, 0.01, 0.06),        # rad per step
    "turn_follow": (1.0, 0.0, 1.0),         # fraction of the turn applied to the hand orientation
    "unlock_a": (1.2, 1.0, 1.45),           # measured turn that counts as unlatched
    "turn_hold": (25, 5, 60),               # steps to wait at turn_max before pulling anyway
    "open_max": (0.38, 0.32, 0.45),         # commanded door angle (rad)
    "open_rate": (0.008, 0.003, 0.02),      # rad per step
    # vision
    "yaw_trust": (1.0, 0.0, 1.0),
    "hue_low": (7, 0, 15),
    "hue_high": (26, 18, 34),
    "sat_min": (70, 30, 150),
    "val_min": (45, 20, 120),
    "vision_frames": (3, 1, 6),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

HANDLE_PRIOR = np.array([-0.14, -0.25, 1.075])
HANDLE_BOX_LOW = np.array([-0.32, -0.305, 1.00])
HANDLE_BOX_HIGH = np.array([0.08, -0.17, 1.17])


def _axis_rot(axis, angle):
    a = np.asarray(axis, dtype=float)
    a = a / max(float(np.linalg.norm(a)), 1e-9)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _brass_mask(rgb, bgr=False):
    code = cv2.COLOR_BGR2HSV if bgr else cv2.COLOR_RGB2HSV
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), code)
    h = hsv[..., 0]
    s = hsv[..., 1]
    v = hsv[..., 2]
    m = (h >= P["hue_low"]) & (h <= P["hue_high"]) & (s >= P["sat_min"]) & (v >= P["val_min"])
    m[:, 120:] = False
    m[:40, :] = False
    m[215:, :] = False
    return m


class Vision:
    def reset(self, camera):
        self._camera = camera
        self._estimates = []
        self._calls = 0
        self._done_looking = False

    def _fit(self, pts):
        pts = np.asarray(pts, dtype=float)
        if pts.ndim != 2 or len(pts) < 10:
            return None
        x_end = float(np.percentile(pts[:, 0], 2.0))
        lever = pts[pts[:, 0] < x_end + 0.10]
        if len(lever) < 10:
            lever = pts
        top, face = top_face(lever, tolerance=0.006, percentile=90.0)
        if face is None:
            face = lever
        face = np.asarray(face, dtype=float)
        if face.ndim != 2 or len(face) < 6:
            face = lever
        hx = x_end + 0.025
        hy = float(np.median(face[:, 1]))
        hz = float(top) - 0.02
        yaw = 0.0
        xs = face[:, 0]
        ys = face[:, 1]
        if len(face) >= 10 and float(np.ptp(xs)) > 0.04:
            xm = xs - xs.mean()
            slope = float(np.sum(xm * (ys - ys.mean())) / max(float(np.sum(xm * xm)), 1e-9))
            yaw = math.atan(slope)
        yaw = float(np.clip(yaw, -0.2, 0.2))
        if not (-0.22 < hx < -0.06 and -0.30 < hy < -0.20 and 1.03 < hz < 1.12):
            return None
        hz = float(np.clip(hz, 1.06, 1.09))
        return np.array([hx, hy, hz, yaw])

    def _detect(self, obs):
        camera = self._camera if self._camera is not None else obs.camera
        rgb = obs.rgb
        depth = obs.depth
        for bgr in (False, True):
            mask = _brass_mask(rgb, bgr)
            if int(mask.sum()) < 15:
                continue
            pts = blob_points(camera, mask, depth, low=HANDLE_BOX_LOW, high=HANDLE_BOX_HIGH,
                              min_points=15)
            if pts is None or len(pts) < 15:
                continue
            est = self._fit(pts)
            if est is not None:
                return est
        return None

    def __call__(self, obs):
        self._calls += 1
        if not self._done_looking:
            est = None
            try:
                est = self._detect(obs)
            except Exception:
                est = None
            if est is not None:
                self._estimates.append(est)
            if len(self._estimates) >= int(P["vision_frames"]) or self._calls >= 8:
                self._done_looking = True
        if self._estimates:
            e = np.median(np.array(self._estimates), axis=0)
            detected = True
        else:
            e = np.array([HANDLE_PRIOR[0], HANDLE_PRIOR[1], HANDLE_PRIOR[2], 0.0])
            detected = False
        return {
            "handle_pos": np.array(e[:3], dtype=float),
            "handle_detected": detected,
            "handle_yaw": float(e[3]),
            "eef_pos": np.asarray(obs.eef_pos, dtype=float),
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": obs.step,
        }


class Controller:
    phase = "approach"

    def reset(self):
        self.phase = "approach"
        self._t = 0
        self._grip = -1.0
        self._geo_locked = False
        self._yaw_ref = None
        self._retries = 0
        self._dz_extra = 0.0
        self._z_hist = []
        self._close_pos = None
        self._g_prev = None
        self._E0 = None
        self._a_cmd = 0.0
        self._a_hold = 0.0
        self._hold = 0
        self._th_cmd = 0.0
        self._bumps = 0
        self._rec_start = None
        self._rec_dir = None
        self._rec_R = None
        self._h = HANDLE_PRIOR.copy()
        self._u = np.array([1.0, 0.0, 0.0])
        self._n = np.array([0.0, 1.0, 0.0])
        self._hub = self._h + P["hub_r"] * self._u
        self._hinge = self._hub - P["hinge_d"] * self._u - P["hub_n"] * self._n
        self._R_down = None
        self._G = None
        self._pre = None

    def _goto(self, name):
        self.phase = name
        self._t = 0

    def _update_geometry(self, f):
        h = np.asarray(f["handle_pos"], dtype=float)
        psi = float(np.clip(float(f.get("handle_yaw", 0.0)) * P["yaw_trust"], -0.2, 0.2))
        u = np.array([math.cos(psi), math.sin(psi), 0.0])
        n = np.array([-math.sin(psi), math.cos(psi), 0.0])
        self._h = h
        self._u = u
        self._n = n
        self._hub = h + P["hub_r"] * u
        self._hinge = self._hub - P["hinge_d"] * u - P["hub_n"] * n
        fa = np.asarray(finger_axis(0.0), dtype=float)
        c = math.atan2(float(fa[1]), float(fa[0]))
        base = wrap_angle(math.atan2(n[1], n[0]) - c)
        cands = [base, wrap_angle(base + math.pi)]
        ref = self._yaw_ref
        if ref is None:
            ref = float(gripper_yaw(f["eef_quat"]))
        yaw = min(cands, key=lambda y: abs(wrap_angle(y - ref)))
        self._yaw_ref = yaw
        self._R_down = np.asarray(down_orientation(yaw), dtype=float)
        self._G = (h + P["grasp_dx"] * u + P["grasp_dy"] * n
                   + np.array([0.0, 0.0, P["grasp_dz"] + self._dz_extra]))
        self._pre = np.array([self._G[0], self._G[1], h[2] + P["approach_h"]])

    def _held_pose(self, a, th):
        T = _axis_rot(self._n, -a)
        Tf = _axis_rot(self._n, -P["turn_follow"] * a)
        p = self._hub + T @ (self._E0 - self._hub)
        R = Tf @ self._R_down
        if th != 0.0:
            Rz = _axis_rot(np.array([0.0, 0.0, 1.0]), th)
            p = self._hinge + Rz @ (p - self._hinge)
            R = Rz @ R
        return p, R

    def _a_est(self, eef):
        v0 = self._E0 - self._hub
        v = eef - self._hub
        phi0 = math.atan2(float(v0[2]), float(v0 @ self._u))
        phi = math.atan2(float(v[2]), float(v @ self._u))
        return wrap_angle(phi - phi0)

    def _th_est(self, eef):
        p0, _ = self._held_pose(self._a_hold, 0.0)
        w0 = p0[:2] - self._hinge[:2]
        w = eef[:2] - self._hinge[:2]
        return wrap_angle(math.atan2(float(w[1]), float(w[0])) - math.atan2(float(w0[1]), float(w0[0])))

    def get_action(self, features):
        try:
            return self._act(features)
        except Exception:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self._grip)]

    def _act(self, f):
        eef = np.asarray(f["eef_pos"], dtype=float)
        quat = np.asarray(f["eef_quat"], dtype=float)
        g = float(np.asarray(f["gripper_qpos"], dtype=float)[0])
        if not self._geo_locked or self._R_down is None:
            self._update_geometry(f)
        self._t += 1
        R_cur = quat_to_matrix(quat)
        gain = P["pos_gain"]
        limit = 1.0
        R_t = self._R_down
        target = eef.copy()
        ph = self.phase

        if ph == "approach":
            self._grip = -1.0
            rot_err = float(np.linalg.norm(rotation_vector(R_t @ R_cur.T)))
            target = self._pre.copy()
            if rot_err > 0.15:
                # stay a little further from the door until the hand is aligned
                target = target + max(0.0, 0.07 - P["grasp_dy"]) * self._n
            limit = P["approach_limit"]
            if (float(np.linalg.norm(target - eef)) < 0.012 and rot_err < 0.08 and self._t >= 4) \
                    or self._t > 150:
                self._z_hist = []
                self._goto("descend")

        elif ph == "descend":
            self._grip = -1.0
            target = self._G.copy()
            limit = P["descend_limit"]
            self._z_hist.append(float(eef[2]))
            stalled = (len(self._z_hist) > 8 and (self._z_hist[-7] - float(eef[2])) < 0.001
                       and float(eef[2]) < self._pre[2] - 0.04)
            if abs(float(eef[2]) - target[2]) < 0.006 or stalled or self._t > 80:
                self._geo_locked = True
                cp = self._G + (P["close_dy"] - P["grasp_dy"]) * self._n
                cp[2] = float(eef[2])
                self._close_pos = cp
                self._g_prev = g
                self._goto("close")

        elif ph == "close":
            self._grip = 1.0
            target = self._close_pos.copy()
            settled = abs(g - self._g_prev) < 0.004
            self._g_prev = g
            cs = int(round(P["close_steps"]))
            if (self._t >= cs and settled) or self._t >= cs + 12:
                if g > P["miss_qpos"] and self._retries < 3:
                    self._retries += 1
                    self._dz_extra = [-0.01, 0.01, -0.02][min(self._retries - 1, 2)]
                    self._geo_locked = False
                    self._goto("retry")
                else:
                    self._E0 = eef.copy()
                    self._a_cmd = 0.0
                    self._hold = 0
                    self._goto("turn")

        elif ph == "retry":
            self._grip = -1.0
            target = self._pre.copy()
            if float(eef[2]) < self._pre[2] - 0.02:
                target = np.array([eef[0], eef[1], self._pre[2]])   # rise straight up first
            if (self._t > 8 and float(np.linalg.norm(self._pre - eef)) < 0.015) or self._t > 100:
                self._goto("approach")

        elif ph == "turn":
            self._grip = 1.0
            gain = P["turn_gain"]
            self._a_cmd = min(self._a_cmd + P["turn_rate"], P["turn_max"])
            target, R_t = self._held_pose(self._a_cmd, 0.0)
            a_est = self._a_est(eef)
            if self._a_cmd >= P["turn_max"] - 1e-9:
                self._hold += 1
                if a_est >= P["unlock_a"] or self._hold >= int(round(P["turn_hold"])):
                    self._a_hold = self._a_cmd
                    self._th_cmd = 0.0
                    self._goto("pull")
            if g > P["miss_qpos"] and self._t > 5 and self.phase == "turn":
                self._goto("recover")

        elif ph == "pull":
            self._grip = 1.0
            gain = P["turn_gain"]
            self._th_cmd = min(self._th_cmd + P["open_rate"], P["open_max"])
            target, R_t = self._held_pose(self._a_hold, self._th_cmd)
            th_est = self._th_est(eef)
            if self._th_cmd >= 0.2 and th_est < 0.05 and self._t > 40 and self._bumps < 2:
                # door did not move: the latch probably still holds, turn the handle further
                self._bumps += 1
                self._a_hold = min(self._a_hold + 0.12, 1.7)
                self._th_cmd = max(0.0, th_est)
                self._t = 0
            if g > P["miss_qpos"] and self._t > 5:
                self._goto("recover")

        elif ph == "recover":
            self._grip = -1.0
            if self._rec_start is None:
                a_loc = self._R_down.T @ np.array([0.0, 0.0, -1.0])
                self._rec_dir = R_cur @ a_loc
                self._rec_start = eef.copy()
                self._rec_R = R_cur.copy()
            target = self._rec_start - 0.08 * self._rec_dir   # back off along the hand's axis
            R_t = self._rec_R
            if self._t >= 15:
                self._rec_start = None
                self._geo_locked = False
                self._goto("retry")

        dp = position_action(eef, target, gain, limit)
        dr = orientation_action(quat, R_t, P["rot_gain"], limit=1.0)
        return [float(dp[0]), float(dp[1]), float(dp[2]),
                float(dr[0]), float(dr[1]), float(dr[2]), float(self._grip)]
