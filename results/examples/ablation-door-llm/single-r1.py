"""Front grasp of the door lever.

Approach:
- Vision (unchanged): in the first agentview frames (steps 0-2) segment the brass lever by HSV
  colour, back-project it with depth inside a world box around the door handle, and read off the
  lever's free end (handle_pos), its direction in x-y (the door's yaw) and the lever length. The
  estimate is then locked (no more renders).
- Controller: turn the open gripper in place so that it points horizontally at the door (approach
  axis along -n, the door normal) with the fingers closing vertically; go to a staging point 10 cm
  in front of the lever at lever height, insert straight along -n so the fingers pass above and
  below the lever, and pinch it a few cm in from its free end. A miss retreats along +n with the
  fingers open and retries with a varied grasp spot. Then swing the grasp point down along an arc
  about the hub axis (rolling the hand with the lever) past the latch, and pull the grasp along an
  arc about the door's hinge until the horizon.
"""
import math

import numpy as np
import cv2

from evo_aor.vision import (
    blob_points,
    down_orientation,
    finger_axis,
    hsv_mask,
    orientation_action,
    position_action,
    quat_to_matrix,
    wrap_angle,
)

STRATEGY = ("front grasp: point the open gripper horizontally at the door with the fingers closing "
            "vertically, servo out the arm's offset with a cross-axis integral during the straight "
            "insertion along the door normal, pinch the lever 4.5 cm in from its free end, keep "
            "that learned offset applied through the handle turn and (across the normal) the door "
            "pull so the grip is not yanked, swing the lever down past the latch and pull along an "
            "arc about the hinge, and retreat and re-grasp when the pull sweeps past the door's "
            "range with the grip lost, re-locating the lever by camera about the hinge once the "
            "door stands open")

PARAMS = {
    # vision
    "h_min": (5.0, 0.0, 12.0),
    "h_max": (25.0, 18.0, 29.0),
    "s_min": (80.0, 40.0, 150.0),
    "v_min": (75.0, 40.0, 120.0),
    "lever_half_h": (0.016, 0.010, 0.022),
    "lever_len": (0.12, 0.09, 0.16),
    "hub_vision_weight": (0.5, 0.0, 1.0),
    "yaw_trust": (1.0, 0.0, 1.0),
    # weight of the known lever height (1.075 m on every reset) against the vision estimate
    "z_prior_w": (1.0, 0.0, 1.0),
    # front grasp: grasp point inset from the free end along the lever, eef depth past the lever's
    # centre towards the door (along -n), vertical offset
    "grasp_inset": (0.045, 0.02, 0.07),
    "grasp_depth": (0.010, 0.0, 0.025),
    "grasp_dz": (0.0, -0.015, 0.015),
    # staging distance in front of the lever (+n) and the straight insertion along -n
    "pre_back": (0.10, 0.06, 0.15),
    "orient_tol": (0.25, 0.10, 0.50),
    "approach_gain": (15.0, 5.0, 25.0),
    "approach_tol": (0.012, 0.006, 0.025),
    "insert_rate": (0.006, 0.003, 0.012),
    "insert_gain": (15.0, 5.0, 25.0),
    "insert_limit": (0.7, 0.3, 1.0),
    "grasp_tol": (0.007, 0.004, 0.015),
    "block_en": (0.035, 0.02, 0.06),
    "track_gain": (20.0, 8.0, 30.0),
    "rot_gain": (0.8, 0.3, 1.5),
    "close_steps": (14.0, 8.0, 25.0),
    "miss_q": (0.48, 0.42, 0.51),
    # stall detection
    "jam_window": (12.0, 8.0, 20.0),
    "jam_move": (0.004, 0.002, 0.008),
    # miss recovery
    "retreat_back": (0.08, 0.04, 0.12),
    "retreat_steps": (12.0, 6.0, 20.0),
    "retry_dr": (0.02, 0.0, 0.035),
    "retry_dz": (0.012, 0.0, 0.025),
    "retry_depth": (0.006, 0.0, 0.012),
    # integral correction of the arm's steady-state position offset (approach / insert; frozen in close)
    "ki": (0.10, 0.0, 0.25),
    "i_max": (0.02, 0.0, 0.04),
    "i_zone": (0.04, 0.02, 0.08),
    "i_still": (0.002, 0.001, 0.005),
    # cross-axis (height / along the lever) integral: it learns while the hand moves along the
    # normal, and the approach waits until that error is small, so the fingers meet the lever
    # at its height
    "ki_perp": (0.06, 0.0, 0.15),
    "p_zone": (0.015, 0.005, 0.03),
    "perp_tol": (0.004, 0.002, 0.010),
    # handle turn
    "turn_goal": (1.40, 1.20, 1.55),
    "turn_rate": (0.05, 0.02, 0.10),
    "turn_lead": (0.30, 0.10, 0.60),
    "turn_follow": (1.0, 0.0, 1.0),
    # door pull
    "hinge_dx": (0.31, 0.27, 0.35),
    "hinge_dy": (0.09, 0.06, 0.12),
    "open_goal": (0.40, 0.32, 0.45),
    "open_rate": (0.02, 0.008, 0.04),
    "open_lead": (0.08, 0.03, 0.15),
    "hold_steps": (10.0, 5.0, 40.0),
    # if the arc estimate says open but the episode has not ended, extend the pull goal
    "open_extra_step": (0.05, 0.0, 0.10),
    "open_extra_max": (0.20, 0.0, 0.30),
    # in hold, with the arc estimate at the goal and no success: a gripper this closed holds
    # nothing, so re-grasp instead of sweeping the empty hand until the horizon
    "regrasp_q": (0.49, 0.44, 0.53),
    # after a lost pull the door may stand open: re-detect the lever every few frames and swing
    # the grasp geometry about the hinge by the angle the camera sees (only when it is consistent)
    "live_every": (3.0, 1.0, 6.0),
    "door_min": (0.06, 0.03, 0.12),
    "door_r_tol": (0.03, 0.015, 0.05),
    # a door standing open this far is unlatched: pull at once without turning the handle
    "turn_skip": (0.10, 0.05, 0.45),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

NOMINAL_END = np.array([-0.14, -0.25, 1.075])
LEVER_Z = 1.075
MAX_RETRIES = 6
ZHAT = np.array([0.0, 0.0, 1.0])
# wider box for re-detecting the lever once the door has swung towards +y
LIVE_LOW = np.array([-0.36, -0.36, 1.00])
LIVE_HIGH = np.array([0.12, 0.0, 1.15])


def _rot_axis(axis, angle):
    a = np.asarray(axis, dtype=float).reshape(3)
    nrm = float(np.linalg.norm(a))
    if nrm < 1e-9:
        return np.eye(3)
    a = a / nrm
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _rot_angle(R):
    c = (float(np.trace(np.asarray(R, dtype=float))) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


class Vision:
    def reset(self, camera):
        self._camera = camera
        self._samples = []
        self._locked = None
        self._live = None

    def _detect(self, obs, low=None, high=None):
        cam = obs.camera
        if cam is None:
            cam = self._camera
        rgb = np.ascontiguousarray(obs.rgb)
        depth = np.asarray(obs.depth, dtype=np.float32)
        lower = (int(P["h_min"]), int(P["s_min"]), int(P["v_min"]))
        upper = (int(P["h_max"]), 255, 250)
        mask = np.asarray(hsv_mask(rgb, lower, upper), dtype=bool)
        roi = np.zeros(mask.shape, dtype=bool)
        roi[40:215, 0:125] = True
        mask = np.logical_and(mask, roi)
        if int(mask.sum()) < 15:
            return None
        if low is None:
            low = np.array([-0.34, -0.36, 1.00])
        if high is None:
            high = np.array([0.08, -0.16, 1.15])
        pts = blob_points(cam, mask, depth, low=low, high=high, min_points=15)
        if pts is None:
            return None
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if len(pts) < 15:
            return None

        end_x = float(np.percentile(pts[:, 0], 2.0))
        outer = pts[pts[:, 0] < end_x + 0.06]
        if len(outer) < 6:
            return None
        zt = float(np.percentile(outer[:, 2], 85.0))
        top = outer[outer[:, 2] > zt - 0.008]
        if len(top) < 3:
            top = outer
        y_lever = float(np.median(top[:, 1]))
        z_vis = float(np.clip(zt - P["lever_half_h"], 1.055, 1.095))
        wz = P["z_prior_w"]
        z_lever = wz * LEVER_Z + (1.0 - wz) * z_vis

        psi = 0.0
        y_end = y_lever
        sel = ((pts[:, 0] < end_x + 0.085) & (np.abs(pts[:, 1] - y_lever) < 0.03)
               & (pts[:, 2] > zt - 0.008))
        lev = pts[sel]
        if len(lev) >= 12 and float(np.ptp(lev[:, 0])) > 0.04:
            slope, icpt = np.polyfit(lev[:, 0], lev[:, 1], 1)
            psi = float(np.clip(math.atan(float(slope)), -0.15, 0.15)) * P["yaw_trust"]
            ye = float(icpt + slope * end_x)
            if abs(ye - y_lever) < 0.02:
                y_end = ye

        L = P["lever_len"]
        stem = pts[(pts[:, 1] < y_lever - 0.03) & (pts[:, 0] > end_x + 0.06)]
        if len(stem) >= 10:
            hub_x = float(np.median(stem[:, 0])) - 0.004
            Lv = (hub_x - end_x) / max(math.cos(psi), 0.9)
            if 0.08 < Lv < 0.18:
                w = P["hub_vision_weight"]
                L = w * Lv + (1.0 - w) * L
        end = np.array([end_x, y_end, z_lever])
        if not np.all(np.isfinite(end)):
            return None
        return (end, psi, L)

    def _combine(self):
        if not self._samples:
            return (NOMINAL_END.copy(), 0.0, P["lever_len"], False)
        ends = np.array([s[0] for s in self._samples])
        psi = float(np.mean([s[1] for s in self._samples]))
        L = float(np.mean([s[2] for s in self._samples]))
        return (np.median(ends, axis=0), psi, L, True)

    def __call__(self, obs):
        step = int(obs.step)
        if self._locked is None:
            if step <= 2 or (not self._samples and step <= 4):
                try:
                    est = self._detect(obs)
                except Exception:
                    est = None
                if est is not None:
                    self._samples.append(est)
            if (step >= 2 and self._samples) or step >= 4:
                self._locked = self._combine()
            current = self._combine() if self._locked is None else self._locked
        else:
            current = self._locked
            # keep watching the lever's free end (the door may have been swung open)
            k = max(int(round(P["live_every"])), 1)
            if step > 4 and step % k == 0:
                try:
                    live = self._detect(obs, LIVE_LOW, LIVE_HIGH)
                except Exception:
                    live = None
                if live is not None and np.all(np.isfinite(np.asarray(live[0], dtype=float))):
                    self._live = (np.array(live[0], dtype=float), step)
        end, psi, L, det = current
        if self._live is not None:
            live_pos = np.array(self._live[0], dtype=float)
            live_step = int(self._live[1])
        else:
            live_pos = np.zeros(3)
            live_step = -1000
        return {
            "handle_pos": np.array(end, dtype=float),
            "handle_detected": bool(det),
            "handle_yaw": float(psi),
            "lever_len": float(L),
            "handle_live_pos": live_pos,
            "handle_live_ok": bool(self._live is not None),
            "handle_live_step": live_step,
            "eef_pos": np.asarray(obs.eef_pos, dtype=float),
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": step,
        }


class Controller:
    phase = "orient"

    def reset(self):
        self.phase = "orient"
        self._t = 0
        self._loc = None
        self._sign = None
        self._retries = 0
        self._dr = 0.0
        self._dz = 0.0
        self._extra_depth = 0.0
        self._phi_cmd = 0.0
        self._phi_goal = P["turn_goal"]
        self._phi_ok = 0
        self._turn_tries = 0
        self._lost_q = P["miss_q"]
        self._pull_init = False
        self._pull_start = None
        self._pull_ang0 = 0.0
        self._pull_R = None
        self._theta_cmd = 0.0
        self._best_theta = 0.0
        self._best_t = 0
        self._pulls = 0
        self._open_extra = 0.0
        self._hist = []
        self._ib = np.zeros(3)
        self._prev_eef = None
        self._hold_pos = None
        self._retreat_pos = None
        self._ins_s = 0.0
        self._lever_z = float(NOMINAL_END[2])
        self._door = 0.0
        self._end0 = NOMINAL_END.copy()
        self._H = NOMINAL_END.copy()
        self._live_end = None
        self._live_step = -1000
        self._step = 0

    def _go(self, name):
        self.phase = name
        self._t = 0
        self._hist = []

    # ---------------------------------------------------------------- geometry
    def _local_axes(self):
        # the gripper's approach and finger-closing axes in its own frame, read off the
        # helpers for the straight-down pose (so no assumption about the gripper's frame)
        Rd = np.asarray(down_orientation(0.0), dtype=float).reshape(3, 3)
        a_loc = Rd.T @ np.array([0.0, 0.0, -1.0])
        fa = np.asarray(finger_axis(0.0), dtype=float).reshape(-1)
        fw = np.array([float(fa[0]), float(fa[1]), 0.0])
        nf = float(np.linalg.norm(fw))
        if nf < 1e-6:
            fw = np.array([1.0, 0.0, 0.0])
        else:
            fw = fw / nf
        f_loc = Rd.T @ fw
        f_loc = f_loc - float(f_loc @ a_loc) * a_loc
        f_loc = f_loc / max(float(np.linalg.norm(f_loc)), 1e-9)
        b_loc = np.cross(a_loc, f_loc)
        return np.vstack([a_loc, f_loc, b_loc])

    def _front_R(self, sign):
        # approach axis -> -n (towards the door), finger axis -> vertical
        A = -self._n
        F = sign * ZHAT
        B = np.cross(A, F)
        return np.column_stack([A, F, B]) @ self._loc

    def _geometry(self, f, quat):
        end = np.asarray(f["handle_pos"], dtype=float).reshape(3)
        if not np.all(np.isfinite(end)):
            end = NOMINAL_END.copy()
        psi = float(f.get("handle_yaw", 0.0))
        L = float(f.get("lever_len", P["lever_len"]))
        c, s = math.cos(psi), math.sin(psi)
        hx, hy = P["hinge_dx"], P["hinge_dy"]
        # the hinge, from the lever as vision saw it with the door shut
        self._H = np.array([end[0] - (c * hx - s * hy), end[1] - (s * hx + c * hy), end[2]])
        self._end0 = end.copy()
        if self._door > 1e-6:
            # the door stands open by _door (seen after a lost pull): swing the lever about the hinge
            cd, sd = math.cos(self._door), math.sin(self._door)
            rx, ry = float(end[0] - self._H[0]), float(end[1] - self._H[1])
            end = np.array([self._H[0] + cd * rx - sd * ry, self._H[1] + sd * rx + cd * ry,
                            float(end[2])])
            psi = psi + self._door
            c, s = math.cos(psi), math.sin(psi)
        self._u = np.array([c, s, 0.0])           # from free end towards hub
        self._n = np.array([-s, c, 0.0])          # hub axis / door normal (+y, away from the door)
        self._lever_z = float(end[2])
        self._hub = end + L * self._u
        r0 = L - P["grasp_inset"]
        self._r = float(np.clip(r0 - self._dr, 0.04, max(L - 0.015, 0.05)))
        if self._loc is None:
            self._loc = self._local_axes()
        if self._sign is None:
            Rc = np.asarray(quat_to_matrix(quat), dtype=float).reshape(3, 3)
            best = None
            for sgn in (1.0, -1.0):
                ang = _rot_angle(self._front_R(sgn) @ Rc.T)
                if best is None or ang < best[0]:
                    best = (ang, sgn)
            self._sign = best[1]
        self._R0 = self._front_R(self._sign)
        self._a_local = np.array(self._loc[0], dtype=float)

    def _depth(self):
        return P["grasp_depth"] + self._extra_depth

    def _lever_point(self, phi):
        c, s = math.cos(phi), math.sin(phi)
        dz = P["grasp_dz"] + self._dz
        return (self._hub - self._r * (c * self._u + s * ZHAT)
                + dz * (c * ZHAT - s * self._u))

    def _R_turn(self, phi):
        return _rot_axis(self._n, -phi * P["turn_follow"]) @ self._R0

    def _eef_target(self, phi):
        R = self._R_turn(phi)
        return self._lever_point(phi) + self._depth() * (R @ self._a_local), R

    def _phi_act(self, eef, quat):
        Rc = np.asarray(quat_to_matrix(quat), dtype=float).reshape(3, 3)
        g = eef - self._depth() * (Rc @ self._a_local)
        rel = g - self._hub
        along = -float(rel @ self._u)
        down = -float(rel[2])
        return math.atan2(down, along)

    def _theta(self, eef):
        d = eef[:2] - self._H[:2]
        return wrap_angle(math.atan2(d[1], d[0]) - self._pull_ang0)

    def _rerr(self, R, quat):
        Rc = np.asarray(quat_to_matrix(quat), dtype=float).reshape(3, 3)
        return _rot_angle(R @ Rc.T)

    def _act(self, eef, quat, target, R, gain, grip, limit=1.0):
        pos = np.asarray(position_action(eef, target, gain, limit), dtype=float).reshape(3)
        rot = np.asarray(orientation_action(quat, R, P["rot_gain"], 1.0), dtype=float).reshape(3)
        return [float(v) for v in pos] + [float(v) for v in rot] + [float(grip)]

    def _servo(self, eef, target, learn=True):
        # integral (anti-windup) correction of the OSC's steady-state offset: it learns only
        # while the hand is nearly still close to its target, so transients do not wind it up
        target = np.asarray(target, dtype=float).reshape(3)
        eef = np.asarray(eef, dtype=float).reshape(3)
        e = target - eef
        still = (self._prev_eef is not None
                 and float(np.linalg.norm(eef - self._prev_eef)) < P["i_still"])
        if learn:
            n = np.asarray(self._n, dtype=float).reshape(3)
            e_along = float(e @ n)
            e_perp = e - e_along * n
            # across the insertion axis (height, along the lever) the arm's offset is steady-state
            # even while the hand moves along the normal, so learn it then too
            if float(np.linalg.norm(e_perp)) < P["p_zone"] and abs(e_along) < 0.06:
                self._ib = self._ib + P["ki_perp"] * e_perp
            if still and float(np.linalg.norm(e)) < P["i_zone"]:
                self._ib = self._ib + P["ki"] * e
            self._ib = np.clip(self._ib, -P["i_max"], P["i_max"])
        self._prev_eef = eef.copy()
        return target + self._ib

    def _stalled(self, eef):
        self._hist.append(np.asarray(eef, dtype=float).reshape(3).copy())
        w = max(int(round(P["jam_window"])), 2)
        if len(self._hist) > w:
            self._hist = self._hist[-w:]
        if len(self._hist) < w:
            return False
        return float(np.linalg.norm(self._hist[-1] - self._hist[0])) < P["jam_move"]

    def _retry(self):
        # vary the grasp on a schedule instead of repeating the same miss
        self._retries += 1
        k = self._retries
        if k == 1:
            self._extra_depth = P["retry_depth"]
        elif k == 2:
            self._dr = P["retry_dr"]
        elif k == 3:
            self._dz = P["retry_dz"]
        elif k == 4:
            self._dz = -P["retry_dz"]
        else:
            self._dz = 0.0
            self._extra_depth = P["retry_depth"]
            self._dr = 2.0 * P["retry_dr"] if k == 5 else 0.0
        self._phi_cmd = 0.0
        self._phi_ok = 0
        self._pull_init = False
        self._theta_cmd = 0.0
        # keep the cross-axis offset the arm showed (same pose next time); drop the along-normal
        # part, which a stall against the lever winds up
        self._ib = self._ib - float(self._ib @ self._n) * self._n
        self._retreat_pos = None
        self._go("retreat")

    # ---------------------------------------------------------------- phases
    def get_action(self, features):
        f = features
        eef = np.asarray(f["eef_pos"], dtype=float).reshape(3)
        quat = np.asarray(f["eef_quat"], dtype=float).reshape(4)
        q0 = float(np.asarray(f["gripper_qpos"], dtype=float).reshape(-1)[0])
        self._step = int(f.get("step", self._step + 1))
        if bool(f.get("handle_live_ok", False)):
            lp = np.asarray(f.get("handle_live_pos", np.zeros(3)), dtype=float).reshape(-1)
            if lp.size == 3 and np.all(np.isfinite(lp)):
                self._live_end = lp.copy()
                self._live_step = int(f.get("handle_live_step", -1000))
        self._geometry(f, quat)
        self._t += 1
        ph = self.phase
        if ph == "orient":
            return self._orient(eef, quat)
        if ph == "approach":
            return self._approach(eef, quat)
        if ph == "insert":
            return self._insert(eef, quat)
        if ph == "close":
            return self._close(eef, quat, q0)
        if ph == "retreat":
            return self._retreat(eef, quat)
        if ph == "turn":
            return self._turn(eef, quat, q0)
        if ph == "pull":
            return self._pull(eef, quat, q0)
        if ph == "hold":
            return self._hold(eef, quat, q0)
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]

    def _orient(self, eef, quat):
        # turn the open gripper in place (rising to at least lever height) until it points at
        # the door with the fingers closing vertically
        if self._hold_pos is None:
            self._hold_pos = eef.copy()
            self._hold_pos[2] = max(float(eef[2]), self._lever_z)
        _, R = self._eef_target(0.0)
        act = self._act(eef, quat, self._hold_pos, R, P["approach_gain"], -1.0)
        if self._rerr(R, quat) < P["orient_tol"] or self._t > 40:
            self._go("approach")
        return act

    def _approach(self, eef, quat):
        G, R = self._eef_target(0.0)
        S = G + P["pre_back"] * self._n
        act = self._act(eef, quat, self._servo(eef, S), R, P["approach_gain"], -1.0)
        d = eef - S
        err = float(np.linalg.norm(d))
        perr = float(np.linalg.norm(d - float(d @ self._n) * self._n))
        rerr = self._rerr(R, quat)
        aligned = err < P["approach_tol"] and perr < P["perp_tol"] and rerr < 0.12
        if (aligned or (self._t > 70 and err < 0.025 and perr < 2.0 * P["perp_tol"])
                or self._t > 110):
            self._ins_s = 0.0
            self._go("insert")
        return act

    def _insert(self, eef, quat):
        # move straight in along -n so the open fingers pass above and below the lever
        G, R = self._eef_target(0.0)
        D = max(P["pre_back"], 0.02)
        self._ins_s = min(1.0, self._ins_s + P["insert_rate"] / D)
        target = G + (1.0 - self._ins_s) * D * self._n
        act = self._act(eef, quat, self._servo(eef, target), R, P["insert_gain"], -1.0,
                        limit=P["insert_limit"])
        err = float(np.linalg.norm(eef - G))
        en = float(np.dot(eef - G, self._n))
        stalled = self._stalled(eef)
        ramp = D / max(P["insert_rate"], 1e-4)
        if err < P["grasp_tol"] or (self._ins_s >= 1.0 and self._t > ramp + 20):
            self._go("close")
        elif stalled:
            if en > P["block_en"] and self._retries < MAX_RETRIES:
                # blocked well in front of the lever: a finger is on it, try another spot
                self._retry()
            else:
                # blocked near the grasp depth (palm on the lever) or settled: close here
                self._go("close")
        return act

    def _close(self, eef, quat, q0):
        G, R = self._eef_target(0.0)
        act = self._act(eef, quat, self._servo(eef, G, learn=False), R, P["track_gain"], 1.0)
        if self._t >= int(round(P["close_steps"])):
            if q0 > P["miss_q"] and self._retries < MAX_RETRIES:
                self._retry()
            else:
                self._lost_q = max(P["miss_q"], q0 + 0.04)
                self._phi_cmd = 0.0
                self._phi_ok = 0
                if self._door > P["turn_skip"]:
                    # the door already stands open, so it is unlatched: pull straight away
                    self._pull_init = False
                    self._go("pull")
                else:
                    self._go("turn")
        return act

    def _retreat(self, eef, quat):
        # open the fingers first, then back out along +n (away from the door)
        if self._retreat_pos is None:
            self._retreat_pos = eef.copy()
        _, R = self._eef_target(0.0)
        target = self._retreat_pos.copy()
        if self._t > 4:
            target = target + P["retreat_back"] * self._n
        act = self._act(eef, quat, target, R, P["approach_gain"], -1.0)
        if self._t >= int(round(P["retreat_steps"])):
            if self._pulls > 0:
                # a pull may have swung the door: re-aim the grasp where the camera sees the lever
                beta = self._door_from_live()
                if beta is not None:
                    self._door = float(min(beta, 0.42)) if beta > P["door_min"] else 0.0
            self._go("approach")
        return act

    def _door_from_live(self):
        # the door's opening angle from the lever's free end as the camera sees it now (hand backed
        # off), about the hinge estimated from the shut-door view; None when stale or inconsistent
        if self._live_end is None or self._step - self._live_step > 4:
            return None
        rel0 = np.asarray(self._end0[:2] - self._H[:2], dtype=float)
        rel1 = np.asarray(self._live_end[:2] - self._H[:2], dtype=float)
        r0 = float(np.linalg.norm(rel0))
        r1 = float(np.linalg.norm(rel1))
        if r0 < 0.1 or abs(r1 - r0) > P["door_r_tol"]:
            return None
        beta = wrap_angle(math.atan2(float(rel1[1]), float(rel1[0]))
                          - math.atan2(float(rel0[1]), float(rel0[0])))
        if beta < -0.06 or beta > 0.5:
            return None
        return float(beta)

    def _turn(self, eef, quat, q0):
        phi_act = self._phi_act(eef, quat)
        goal = self._phi_goal
        self._phi_cmd = min(self._phi_cmd + P["turn_rate"], goal,
                            max(phi_act, 0.0) + P["turn_lead"])
        target, R = self._eef_target(self._phi_cmd)
        # keep the arm-offset correction that placed the hand for the close (frozen, no learning
        # here): dropping it would yank the pinched hand by -ib the moment the turn starts
        target = target + self._ib
        act = self._act(eef, quat, target, R, P["track_gain"], 1.0)
        if self._t > 6 and q0 > self._lost_q and self._retries < MAX_RETRIES:
            self._retry()
            return act
        if phi_act >= goal - 0.10:
            self._phi_ok += 1
        else:
            self._phi_ok = 0
        if self._phi_ok >= 3 or self._t > goal / max(P["turn_rate"], 1e-3) + 40:
            self._go("pull")
        return act

    def _pull(self, eef, quat, q0):
        if not self._pull_init:
            self._pull_init = True
            self._pull_start = eef.copy()
            d = eef[:2] - self._H[:2]
            self._pull_ang0 = math.atan2(d[1], d[0])
            self._pull_R = self._R_turn(self._phi_cmd)
            self._theta_cmd = 0.0
        if self._t == 1:
            self._best_theta = self._theta(eef)
            self._best_t = 1
            self._pulls += 1
        theta = self._theta(eef)
        goal = P["open_goal"] + self._open_extra
        self._theta_cmd = min(self._theta_cmd + P["open_rate"], goal,
                              max(theta, 0.0) + P["open_lead"])
        act = self._hold_action(eef, quat)
        if theta > self._best_theta + 0.005:
            self._best_theta = theta
            self._best_t = self._t
        # no exit on a rising q0: a slipping but still-held grip keeps pulling the door
        if theta >= goal - 0.02:
            self._go("hold")
        elif self._t - self._best_t > 25 or self._t > 160:
            if theta < 0.05 and self._turn_tries < 2:
                # door did not move: the latch is probably still engaged, turn further
                self._turn_tries += 1
                self._phi_goal = min(self._phi_goal + 0.1, 1.57)
                self._phi_ok = 0
                self._pull_init = False
                self._go("turn")
            else:
                self._go("hold")
        return act

    def _hold_action(self, eef, quat):
        Rz = _rot_axis(ZHAT, self._theta_cmd)
        target = self._H + Rz @ (self._pull_start - self._H)
        target[2] = self._pull_start[2]
        # compensate the arm's offset across the door normal (height, along the lever) so the
        # grip does not drift at the pull start; the along-normal part would fight the pull
        ib_p = self._ib - float(self._ib @ self._n) * self._n
        target = target + ib_p
        R = Rz @ self._pull_R
        return self._act(eef, quat, target, R, P["track_gain"], 1.0)

    def _hold(self, eef, quat, q0):
        if self._pull_start is None:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        act = self._hold_action(eef, quat)
        theta = self._theta(eef)
        if self._t >= int(round(P["hold_steps"])):
            # never end the episode here (success ends it): if the arc estimate says the door is
            # at the goal but it has not counted as open, the hand has either lost the lever (the
            # gripper is shut on nothing, or the goal extension is spent: the door's range is only
            # 0.4 rad) -> retreat and re-grasp; otherwise extend the goal and pull again
            if theta >= P["open_goal"] + self._open_extra - 0.02:
                lost = (q0 > P["regrasp_q"]
                        or self._open_extra >= P["open_extra_max"] - 1e-6)
                if lost and self._retries < MAX_RETRIES:
                    self._open_extra = 0.0
                    self._retry()
                    return act
                self._open_extra = min(self._open_extra + P["open_extra_step"],
                                       P["open_extra_max"])
            self._go("pull")
        return act
