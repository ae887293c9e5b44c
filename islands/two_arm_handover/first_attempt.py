"""First attempt, written from the system prompt alone (no parent program, no episode feedback).

Approach: while arm 0 is still raised, the Vision finds the light-wood handle on the table
(HSV colour mask + depth back-projection inside the table's world box), fits its axis by PCA
of the top-face points, corrects the centre when the blob is cut by the image's left edge, and
tells the head end from the other by looking for tall, non-wood points 9 cm from the centre along
the axis. Two grip points are chosen on the handle, one on each side of its centre, away from
the head. Arm 0 grasps top-down (fingers across the handle) at the grip point with the lower y,
lifts, and carries the hammer to a mid-air handover pose while turning its wrist so the handle
points along +y towards arm 1. Arm 1 waits at a staging pose, predicts the other grip point from
arm 0's pose (refined in height and sideways by wood-coloured points seen in the air), hovers,
descends, closes; once its gripper reads "holding", arm 0 opens, rises and backs away, and arm 1
lifts a little and holds. Failed grasps are detected from the gripper joint and retried.
"""
import math

import numpy as np

from evo_aor.vision import (
    down_orientation,
    finger_axis,
    gripper_yaw,
    hsv_mask,
    largest_component,
    orientation_action,
    position_action,
    top_face,
    wrap_angle,
)

STRATEGY = ("arm 0 grasps the handle top-down on the side nearer itself, lifts it and turns it "
            "to point at arm 1 mid-air; arm 1 grasps the other side of the handle top-down, "
            "then arm 0 opens and backs away")

PARAMS = {
    # vision
    "wood_h_lo": (4.0, 0.0, 12.0),
    "wood_h_hi": (28.0, 20.0, 40.0),
    "wood_s_lo": (40.0, 20.0, 80.0),
    "wood_v_lo": (70.0, 30.0, 140.0),
    "handle_half_len": (0.07, 0.06, 0.08),
    "head_offset": (0.09, 0.08, 0.10),
    "detect_min_z": (0.95, 0.90, 0.97),
    "n_lock": (3, 1, 6),
    # grasp geometry (distances along the handle from its centre)
    "grip_head_side": (0.042, 0.015, 0.052),
    "grip_free_side": (0.048, 0.025, 0.060),
    "hover_h": (0.10, 0.05, 0.16),
    "grasp_dz": (0.004, -0.006, 0.014),
    # handover (midpoint between the two grip points)
    "handover_x": (0.0, -0.12, 0.12),
    "handover_y": (0.0, -0.08, 0.08),
    "handover_z": (1.00, 0.94, 1.12),
    "a1_grasp_dz": (0.004, -0.008, 0.014),
    "a1_hover_h": (0.06, 0.04, 0.12),
    "a1_stage_dy": (0.10, 0.05, 0.18),
    "a1_stage_dz": (0.06, 0.03, 0.12),
    "air_blend": (0.6, 0.0, 1.0),
    # control
    "pos_gain": (12.0, 5.0, 20.0),
    "fine_gain": (14.0, 6.0, 25.0),
    "move_limit": (1.0, 0.4, 1.0),
    "carry_limit": (0.8, 0.3, 1.0),
    "descend_limit": (0.6, 0.2, 1.0),
    "rot_gain": (0.6, 0.2, 1.0),
    "rot_limit": (0.5, 0.2, 1.0),
    "xy_tol": (0.008, 0.003, 0.015),
    "z_tol": (0.006, 0.003, 0.012),
    "yaw_tol": (0.08, 0.03, 0.20),
    "settle_tol": (0.012, 0.005, 0.03),
    "close_steps": (15, 10, 25),
    "release_steps": (12, 6, 20),
    "hold_min": (0.15, 0.05, 0.30),
    "hold_max": (0.47, 0.43, 0.50),
    "lift_clear": (0.10, 0.05, 0.16),
    "retry_z": (1.00, 0.97, 1.08),
    "retreat_up": (0.08, 0.04, 0.15),
    "retreat_back": (0.15, 0.05, 0.25),
    "a1_final_lift": (0.03, 0.0, 0.08),
}
P = {name: spec[0] for name, spec in PARAMS.items()}


def _arm_state(a):
    try:
        return (np.asarray(a.eef_pos, float).reshape(3),
                np.asarray(a.eef_quat, float).reshape(4),
                np.asarray(a.gripper_qpos, float).reshape(-1))
    except AttributeError:
        return (np.asarray(a["eef_pos"], float).reshape(3),
                np.asarray(a["eef_quat"], float).reshape(4),
                np.asarray(a["gripper_qpos"], float).reshape(-1))


def _rot2(a, v):
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _unit(v):
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        return np.array([1.0, 0.0])
    return v / n


class Vision:
    def reset(self, camera):
        self.camera = camera
        self._grid = None
        self._buf = []
        self._mode_prev = False
        self._est = (np.array([0.0, -0.45]), np.array([1.0, 0.0]), 0.818)
        self._have = False

    # ------------------------------------------------------------------
    def _points(self, depth):
        H, W = depth.shape
        if self._grid is None or self._grid[0].size != H * W:
            rr, cc = np.mgrid[0:H, 0:W]
            self._grid = (rr.reshape(-1), cc.reshape(-1))
        d = depth.reshape(-1).astype(np.float64)
        valid = np.isfinite(d) & (d > 0.05) & (d < 3.0)
        dd = np.where(valid, d, 1.0)
        pts = np.asarray(self.camera.backproject(self._grid[0], self._grid[1], dd), float)
        return pts.reshape(-1, 3), valid

    def _wood(self, rgb):
        lo = (int(P["wood_h_lo"]), int(P["wood_s_lo"]), int(P["wood_v_lo"]))
        hi = (int(P["wood_h_hi"]), 255, 255)
        return np.asarray(hsv_mask(rgb, lo, hi), bool)

    def _detect_table(self, rgb, depth):
        H, W = rgb.shape[0], rgb.shape[1]
        depth = np.asarray(depth, float).reshape(H, W)
        pts, valid = self._points(depth)
        wood = self._wood(rgb).reshape(-1)
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        inbox = valid & (x > -0.42) & (x < 0.42) & (y > -0.63) & (y < -0.27) & (z > 0.806) & (z < 0.86)
        m = (wood & inbox).reshape(H, W)
        comp = largest_component(m, min_area=12)
        if comp is None:
            return None
        idx = np.flatnonzero(np.asarray(comp, bool).reshape(-1))
        if idx.size < 12:
            return None
        cp = pts[idx]
        top, face = top_face(cp, tolerance=0.008, percentile=90.0)
        face = np.asarray(face, float).reshape(-1, 3)
        if len(face) < 8:
            face = cp
        fxy = face[:, :2]
        mu = fxy.mean(axis=0)
        cov = np.cov((fxy - mu).T)
        w, v = np.linalg.eigh(cov)
        u = _unit(v[:, int(np.argmax(w))])
        n = np.array([-u[1], u[0]])
        s_all = (cp[:, :2] - mu) @ u
        smin = float(np.percentile(s_all, 1))
        smax = float(np.percentile(s_all, 99))
        L = P["handle_half_len"]
        cs = 0.5 * (smin + smax)
        cols = idx % W
        edge = cols <= 1
        if int(np.count_nonzero(edge)) >= 2 and (smax - smin) < 2.0 * L - 0.005:
            se = float(s_all[edge].mean())
            if abs(se - smin) < abs(se - smax):
                cs = smax - L
            else:
                cs = smin + L
        t_med = float(np.median((fxy - mu) @ n))
        c = mu + cs * u + t_med * n
        zc = float(np.clip(float(top) - 0.018, 0.81, 0.83))

        # which end carries the head: tall, non-wood points 9 cm along the axis
        off = P["head_offset"]
        notwood = ~wood
        res = []
        for sgn in (1.0, -1.0):
            q = c + sgn * off * u
            dxy = np.hypot(x - q[0], y - q[1])
            head = int(np.count_nonzero(valid & notwood & (dxy < 0.02) & (z > 0.826) & (z < 0.875)))
            vis = int(np.count_nonzero(valid & (dxy < 0.025) & (z > 0.79) & (z < 0.875)))
            res.append((head, vis))
        (hp, vp), (hm, vm) = res
        conf = True
        if hp >= hm + 3:
            h = u
        elif hm >= hp + 3:
            h = -u
        elif vp < 4 and vm >= 4:
            h = u
        elif vm < 4 and vp >= 4:
            h = -u
        else:
            h = u
            conf = False
        return (c, h, zc, conf)

    def _detect_air(self, rgb, depth):
        H, W = rgb.shape[0], rgb.shape[1]
        depth = np.asarray(depth, float).reshape(H, W)
        pts, valid = self._points(depth)
        wood = self._wood(rgb).reshape(-1)
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        sel = valid & wood & (x > -0.45) & (x < 0.45) & (y > -0.45) & (y < 0.45) & (z > 0.86) & (z < 1.4)
        ap = pts[sel]
        if len(ap) == 0:
            return None
        return ap

    def _estimate(self):
        k = max(1, int(round(P["n_lock"])))
        buf = self._buf[-k:]
        if not buf:
            return
        cs = np.array([b[0] for b in buf])
        c = np.median(cs, axis=0)
        hs = np.zeros(2)
        for b in buf:
            hs = hs + (1.0 if b[3] else 0.2) * b[1]
        if float(np.linalg.norm(hs)) < 1e-6:
            hs = buf[-1][1]
        zc = float(np.median([b[2] for b in buf]))
        self._est = (c, _unit(hs), zc)
        self._have = True

    # ------------------------------------------------------------------
    def __call__(self, obs):
        a0p, a0q, a0g = _arm_state(obs.arms[0])
        a1p, a1q, a1g = _arm_state(obs.arms[1])
        table_mode = bool(a0g[0] < 0.12 and a0p[2] > P["detect_min_z"])
        if table_mode and not self._mode_prev:
            self._buf = []
        self._mode_prev = table_mode
        air_pts = None
        if table_mode:
            try:
                det = self._detect_table(np.asarray(obs.rgb), np.asarray(obs.depth))
            except Exception:
                det = None
            if det is not None:
                self._buf.append(det)
                self._buf = self._buf[-8:]
                self._estimate()
        elif (P["hold_min"] < a0g[0] < P["hold_max"] + 0.03) and a0p[2] > 0.92 and a0p[1] > -0.25:
            try:
                air_pts = self._detect_air(np.asarray(obs.rgb), np.asarray(obs.depth))
            except Exception:
                air_pts = None
        c, h, zc = self._est
        pos = np.array([c[0], c[1], zc])
        return {
            "handle_pos": pos,
            "handle_detected": bool(self._have),
            "hammer_pos": pos.copy(),
            "hammer_detected": bool(self._have),
            "head_dir": np.array(h, float),
            "handle_count": len(self._buf),
            "air_pts": air_pts,
            "eef_pos": np.asarray(obs.eef_pos, float),
            "a0_pos": a0p, "a0_quat": a0q, "a0_grip": a0g,
            "a1_pos": a1p, "a1_quat": a1q, "a1_grip": a1g,
            "step": int(obs.step),
        }


class Controller:
    phase = "detect"

    def reset(self):
        self.phase = "detect"
        self.t = 0
        self.settle = 0
        self.hold0 = None
        self.yaw0 = None
        self.yaw1 = None
        self.plan = False
        self.p0 = None
        self.p1 = None
        self.zc = 0.818
        self.e0g = None
        self.yaw_grasp = 0.0
        self.yawT = 0.0
        self.r = None
        self.a0_hand = None
        self.a1_final = None
        self.air = []
        self.corr_l = 0.0
        self.corr_z = 0.0
        self.a1_frozen = None
        self.retry_xy = None
        self.retries0 = 0
        self.retries1 = 0
        try:
            fa = np.asarray(finger_axis(0.0), float).reshape(-1)
            self.phi_f = math.atan2(float(fa[1]), float(fa[0]))
        except Exception:
            self.phi_f = 0.0

    def _go(self, ph):
        self.phase = ph
        self.t = 0
        self.settle = 0

    def _choose_yaw(self, finger_angle, ref):
        base = finger_angle - self.phi_f
        best = None
        for k in (0, 1):
            d = wrap_angle(base + k * math.pi - ref)
            if best is None or abs(d) < abs(best):
                best = d
        return ref + best

    def _handover_mid(self):
        return np.array([P["handover_x"], P["handover_y"], P["handover_z"]])

    def _plan(self, c, h, zc, y0):
        h = _unit(h)
        c = np.asarray(c, float)[:2]
        pA = c + P["grip_head_side"] * h
        pB = c - P["grip_free_side"] * h
        if pA[1] <= pB[1]:
            self.p0, self.p1 = pA, pB
        else:
            self.p0, self.p1 = pB, pA
        self.zc = float(zc)
        self.yaw0 = self._choose_yaw(math.atan2(h[1], h[0]) + 0.5 * math.pi, y0)
        r = self.p1 - self.p0
        dl = wrap_angle(0.5 * math.pi - math.atan2(r[1], r[0]))
        rr = _rot2(dl, r)
        M = self._handover_mid()
        self.a1_final = M + np.array([0.5 * rr[0], 0.5 * rr[1], 0.0])
        self.plan = True

    def _plan_transport(self):
        r = self.p1 - self.e0g[:2]
        self.r = r
        dl = wrap_angle(0.5 * math.pi - math.atan2(r[1], r[0]))
        self.yawT = self.yaw_grasp + dl
        rr = _rot2(dl, r)
        M = self._handover_mid()
        self.a0_hand = np.array([M[0] - 0.5 * rr[0], M[1] - 0.5 * rr[1], M[2]])
        self.a1_final = np.array([M[0] + 0.5 * rr[0], M[1] + 0.5 * rr[1],
                                  M[2] + (self.zc - self.e0g[2]) + P["a1_grasp_dz"]])

    def _predict_p1(self, a0p, y0):
        dyaw = wrap_angle(y0 - self.yaw_grasp)
        rnow = _rot2(dyaw, self.r)
        p = np.array([a0p[0] + rnow[0], a0p[1] + rnow[1],
                      a0p[2] + (self.zc - self.e0g[2]) + P["a1_grasp_dz"]])
        return p, rnow

    def _a1_yaw(self, rnow):
        fa = math.atan2(rnow[1], rnow[0]) + 0.5 * math.pi
        self.yaw1 = self._choose_yaw(fa, self.yaw1)
        return self.yaw1

    def _air_update(self, f, p1, rnow):
        pts = f.get("air_pts")
        if pts is None:
            return
        pts = np.asarray(pts, float).reshape(-1, 3)
        if len(pts) < 6:
            return
        d = np.hypot(pts[:, 0] - p1[0], pts[:, 1] - p1[1])
        near = pts[d < 0.03]
        if len(near) < 6:
            return
        top = float(np.percentile(near[:, 2], 90))
        face = near[near[:, 2] > top - 0.008]
        zc_est = top - 0.018
        dz = zc_est - (p1[2] - P["a1_grasp_dz"])
        nv = _unit(np.array([-rnow[1], rnow[0]]))
        dl = float(np.median((face[:, :2] - p1[:2]) @ nv))
        self.air.append((dl, dz))

    def _finalize_corr(self):
        if len(self.air) >= 2:
            a = np.array(self.air)
            b = P["air_blend"]
            self.corr_l = float(np.clip(b * np.median(a[:, 0]), -0.02, 0.02))
            self.corr_z = float(np.clip(b * np.median(a[:, 1]), -0.03, 0.03))
        else:
            self.corr_l = 0.0
            self.corr_z = 0.0

    def _p1_corrected(self, a0p, y0):
        p1, rnow = self._predict_p1(a0p, y0)
        nv = _unit(np.array([-rnow[1], rnow[0]]))
        p1 = p1 + np.array([self.corr_l * nv[0], self.corr_l * nv[1], self.corr_z])
        return p1, rnow

    def _a1_staging(self):
        if self.a1_final is not None:
            base = np.array(self.a1_final, float)
        else:
            base = self._handover_mid() + np.array([0.0, 0.045, 0.0])
        return base + np.array([0.0, P["a1_stage_dy"], P["a1_stage_dz"]])

    @staticmethod
    def _arm_cmd(pos, quat, tgt, yaw_t, grip, gain, lim):
        dp = np.asarray(position_action(pos, tgt, gain, lim), float).reshape(3)
        dr = np.asarray(orientation_action(quat, down_orientation(yaw_t), P["rot_gain"], P["rot_limit"]),
                        float).reshape(3)
        return [float(v) for v in dp] + [float(v) for v in dr] + [float(grip)]

    def _holding(self, g):
        return P["hold_min"] < g < P["hold_max"]

    def get_action(self, f):
        a0p = np.asarray(f["a0_pos"], float)
        a0q = np.asarray(f["a0_quat"], float)
        g0 = float(np.asarray(f["a0_grip"]).reshape(-1)[0])
        a1p = np.asarray(f["a1_pos"], float)
        a1q = np.asarray(f["a1_quat"], float)
        g1 = float(np.asarray(f["a1_grip"]).reshape(-1)[0])
        y0 = float(gripper_yaw(a0q))
        y1 = float(gripper_yaw(a1q))
        if self.hold0 is None:
            self.hold0 = a0p.copy()
        if self.yaw0 is None:
            self.yaw0 = y0
        if self.yaw1 is None:
            self.yaw1 = self._choose_yaw(0.0, y1)
        self.t += 1

        close_steps = int(round(P["close_steps"]))
        release_steps = int(round(P["release_steps"]))
        n_lock = max(1, int(round(P["n_lock"])))

        # defaults
        tgt0, yaw0_t, grip0, gain0, lim0 = self.hold0, self.yaw0, -1.0, P["pos_gain"], P["move_limit"]
        tgt1, yaw1_t, grip1, gain1, lim1 = self._a1_staging(), self.yaw1, -1.0, P["pos_gain"], P["move_limit"]

        if self.phase == "detect":
            cnt = int(f.get("handle_count", 0))
            if cnt >= n_lock or (self.t > 30 and cnt >= 1):
                self._plan(np.asarray(f["handle_pos"])[:2], f["head_dir"], float(np.asarray(f["handle_pos"])[2]), y0)
                self._go("a0_hover")
            elif self.t > 60:
                self._plan(np.array([0.0, -0.45]), np.array([1.0, 0.0]), 0.818, y0)
                self._go("a0_hover")

        if self.phase == "a0_hover":
            tgt0 = np.array([self.p0[0], self.p0[1], self.zc + P["hover_h"]])
            yaw0_t = self.yaw0
            e = tgt0 - a0p
            yerr = abs(wrap_angle(yaw0_t - y0))
            if (math.hypot(e[0], e[1]) < P["xy_tol"] and abs(e[2]) < 0.02 and yerr < P["yaw_tol"]) or self.t > 80:
                self._go("a0_descend")

        if self.phase == "a0_descend":
            tgt0 = np.array([self.p0[0], self.p0[1], self.zc + P["grasp_dz"]])
            yaw0_t = self.yaw0
            gain0, lim0 = P["fine_gain"], P["descend_limit"]
            e = tgt0 - a0p
            if (abs(e[2]) < P["z_tol"] and math.hypot(e[0], e[1]) < 1.5 * P["xy_tol"]) or self.t > 45:
                self._go("a0_close")

        if self.phase == "a0_close":
            tgt0 = np.array([self.p0[0], self.p0[1], self.zc + P["grasp_dz"]])
            yaw0_t = self.yaw0
            gain0, lim0 = P["fine_gain"], P["descend_limit"]
            grip0 = 1.0
            if self.t >= close_steps:
                self.e0g = a0p.copy()
                self.yaw_grasp = y0
                self._plan_transport()
                self._go("a0_lift")

        if self.phase == "a0_lift":
            grip0 = 1.0
            tgt0 = np.array([self.e0g[0], self.e0g[1], P["handover_z"]])
            yaw0_t = self.yaw_grasp
            lim0 = P["carry_limit"]
            if a0p[2] > self.zc + 0.05 and not self._holding(g0):
                self._go("retry")
            elif a0p[2] > self.zc + P["lift_clear"] or self.t > 50:
                self._go("a0_transport")

        if self.phase == "a0_transport":
            grip0 = 1.0
            tgt0, yaw0_t, lim0 = self.a0_hand, self.yawT, P["carry_limit"]
            if not self._holding(g0):
                self._go("retry")
            else:
                e = tgt0 - a0p
                yerr = abs(wrap_angle(yaw0_t - y0))
                if float(np.linalg.norm(e)) < P["settle_tol"] and yerr < 0.06:
                    self.settle += 1
                else:
                    self.settle = 0
                if self.settle >= 3 or self.t > 100:
                    self.air = []
                    self._go("a1_stage")

        if self.phase in ("a1_stage", "a1_hover", "a1_descend", "a1_close", "a1_retry"):
            grip0 = 1.0
            tgt0, yaw0_t, lim0 = self.a0_hand, self.yawT, P["carry_limit"]
            if not self._holding(g0):
                self._go("retry")

        if self.phase == "a1_stage":
            p1, rnow = self._predict_p1(a0p, y0)
            yaw1_t = self._a1_yaw(rnow)
            self._air_update(f, p1, rnow)
            tgt1 = p1 + np.array([0.0, P["a1_stage_dy"], P["a1_stage_dz"]])
            if (self.t >= 6 and float(np.linalg.norm(tgt1 - a1p)) < 0.02) or self.t > 60:
                self._finalize_corr()
                self._go("a1_hover")

        if self.phase == "a1_hover":
            p1, rnow = self._p1_corrected(a0p, y0)
            yaw1_t = self._a1_yaw(rnow)
            tgt1 = p1 + np.array([0.0, 0.0, P["a1_hover_h"]])
            gain1 = P["fine_gain"]
            e = tgt1 - a1p
            yerr = abs(wrap_angle(yaw1_t - y1))
            if (math.hypot(e[0], e[1]) < P["xy_tol"] and abs(e[2]) < 0.015 and yerr < P["yaw_tol"]) or self.t > 50:
                self._go("a1_descend")

        if self.phase == "a1_descend":
            p1, rnow = self._p1_corrected(a0p, y0)
            yaw1_t = self._a1_yaw(rnow)
            tgt1 = p1
            gain1, lim1 = P["fine_gain"], P["descend_limit"]
            e = tgt1 - a1p
            if (abs(e[2]) < P["z_tol"] and math.hypot(e[0], e[1]) < 1.5 * P["xy_tol"]) or self.t > 40:
                self.a1_frozen = tgt1.copy()
                self._go("a1_close")

        if self.phase == "a1_close":
            tgt1, yaw1_t = self.a1_frozen, self.yaw1
            gain1, lim1 = P["fine_gain"], P["descend_limit"]
            grip1 = 1.0
            if self.t >= close_steps:
                if self._holding(g1):
                    self._go("a0_release")
                else:
                    self.retries1 += 1
                    self._go("a1_retry")

        if self.phase == "a1_retry":
            yaw1_t = self.yaw1
            grip1 = -1.0
            if self.t < 10:
                tgt1 = self.a1_frozen
            else:
                tgt1 = self.a1_frozen + np.array([0.0, 0.0, P["a1_hover_h"]])
            if self.t > 25:
                self.air = []
                self._go("a1_stage")

        if self.phase == "a0_release":
            tgt0, yaw0_t, lim0 = self.a0_hand, self.yawT, P["carry_limit"]
            grip0 = -1.0
            tgt1, yaw1_t, grip1 = self.a1_frozen, self.yaw1, 1.0
            gain1 = P["fine_gain"]
            if self.t >= release_steps:
                self._go("a0_retreat")

        if self.phase in ("a0_retreat", "hold"):
            grip0 = -1.0
            yaw0_t = self.yawT
            up = self.a0_hand + np.array([0.0, 0.0, P["retreat_up"]])
            if self.phase == "a0_retreat" and self.t < 25 and a0p[2] < up[2] - 0.01:
                tgt0 = up
            else:
                tgt0 = up + np.array([0.0, -P["retreat_back"], 0.0])
            tgt1 = self.a1_frozen + np.array([0.0, 0.0, P["a1_final_lift"]])
            yaw1_t, grip1, lim1 = self.yaw1, 1.0, P["carry_limit"]
            if self.phase == "a0_retreat" and self.t > 45:
                self._go("hold")

        if self.phase == "retry":
            if self.retry_xy is None:
                self.retry_xy = a0p[:2].copy()
                self.retries0 += 1
            grip0 = -1.0
            grip1 = -1.0
            tgt0 = np.array([self.retry_xy[0], self.retry_xy[1], P["retry_z"]])
            yaw0_t = y0
            if (self.t > 8 and a0p[2] > P["detect_min_z"] + 0.005 and g0 < 0.1) or self.t > 60:
                self.hold0 = a0p.copy()
                self.yaw0 = y0
                self.retry_xy = None
                self.a1_frozen = None
                self._go("detect")

        act0 = self._arm_cmd(a0p, a0q, tgt0, yaw0_t, grip0, gain0, lim0)
        act1 = self._arm_cmd(a1p, a1q, tgt1, yaw1_t, grip1, gain1, lim1)
        return act0 + act1
