"""First attempt, written from the system prompt alone (no parent program, no episode feedback).

Approach: the Vision finds the red pot's rim (top face of the red points, square fit gives the
centre and the wall directions modulo 90 degrees) and the green / blue handle loops (HSV masks,
back-projected, kept in a height band around z = 0.93).  The handle axis (handle0 -> handle1) is
taken from the two loop centroids and snapped to the nearest wall normal of the rim fit; each
handle's outer bar is placed `handle_radius` from the pot centre along that axis.  Estimates are
refreshed every few steps and smoothed over the last few.  The Controller latches the estimates,
turns both grippers (pointing down) so the fingers close along the handle axis (across the 2 cm
outer bar), moves both hands above their bars, descends, closes both grippers, checks the grip
from gripper_qpos (a miss closes to about 0.52, a bar grip stops near 0.46; a miss triggers a
retry), then lifts both hands together on a common rate-limited height target and holds the pot
high above the table.
"""
import math
import collections

import numpy as np
import cv2

from evo_aor.vision import (
    blob_points,
    top_face,
    square_fit,
    hsv_mask,
    red_mask,
    down_orientation,
    finger_axis,
    gripper_yaw,
    orientation_action,
    position_action,
    quat_to_matrix,
    rotation_vector,
    wrap_angle,
    yaw_matrix,
)

STRATEGY = "locate pot rim and handle loops, pinch each handle's outer bar from above with fingers across the bar, lift both arms together"

PARAMS = {
    "handle_radius": (0.155, 0.140, 0.170),     # pot centre to middle of a handle's outer bar (m)
    "handle_z": (0.93, 0.91, 0.95),             # height of the handle bars' centre (m)
    "grasp_dz": (-0.005, -0.025, 0.015),        # eef height relative to the bar centre when grasping
    "radial_offset": (0.0, -0.02, 0.02),        # grasp point shift outward along the handle axis
    "pre_height": (0.07, 0.03, 0.15),           # pre-grasp height above the grasp height
    "pos_gain": (20.0, 5.0, 40.0),              # translation action per metre of error
    "rot_gain": (1.0, 0.3, 2.5),                # orientation_action gain
    "align_tol": (0.012, 0.005, 0.03),          # pre-grasp position tolerance (m)
    "rot_tol": (0.08, 0.03, 0.2),               # orientation tolerance (rad)
    "grasp_tol": (0.008, 0.003, 0.02),          # grasp position tolerance (m)
    "close_min_steps": (14, 8, 25),
    "close_max_steps": (25, 15, 40),
    "miss_qpos": (0.495, 0.47, 0.515),          # gripper_qpos[0] above this = closed on nothing
    "lift_z": (1.10, 1.04, 1.20),               # final eef height while lifting
    "lift_rate": (0.006, 0.002, 0.012),         # height-target ramp per step while lifting (m)
    "snap_max_deg": (25.0, 0.0, 45.0),          # snap handle axis to rim-fit wall normal within this
    "vision_every": (5, 1, 20),                 # refresh the vision every this many steps
    "observe_steps": (3, 1, 8),
    "retry_wait": (20, 10, 40),
    "max_retries": (2, 0, 4),
    "align_timeout": (120, 40, 200),
    "descend_timeout": (60, 20, 120),
}
P = {name: spec[0] for name, spec in PARAMS.items()}


def _arr(x, n=None):
    a = np.asarray(x, dtype=float).ravel()
    if n is not None:
        a = a[:n]
    return a


class Vision:
    def reset(self, camera):
        self._cam = camera
        self._hist = collections.deque(maxlen=3)
        self._det = [False, False, False]
        self._feat_cache = None

    def _estimate(self, obs):
        cam = self._cam if self._cam is not None else obs.camera
        rgb = obs.rgb
        depth = obs.depth
        gmask = hsv_mask(rgb, (45, 45, 35), (85, 255, 255))
        bmask = hsv_mask(rgb, (92, 110, 40), (112, 255, 255))
        rmask = red_mask(rgb, min_saturation=100, min_value=50)

        g = blob_points(cam, gmask, depth, low=(-0.35, -0.45, 0.89), high=(0.35, 0.05, 0.975),
                        min_points=15)
        b = blob_points(cam, bmask, depth, low=(-0.35, -0.05, 0.89), high=(0.35, 0.45, 0.975),
                        min_points=15)
        r = blob_points(cam, rmask, depth, low=(-0.25, -0.25, 0.78), high=(0.25, 0.25, 0.99),
                        min_points=30)

        red_c = None
        red_yaw = None
        if r is not None and len(r) >= 30:
            top, face = top_face(r, tolerance=0.008, percentile=98.0)
            if face is not None and 0.92 < float(top) < 0.965 and len(face) >= 20:
                cxy, yaw = square_fit(face)
                cxy = _arr(cxy, 2)
                if math.hypot(cxy[0], cxy[1]) < 0.08:
                    red_c = cxy
                    red_yaw = float(yaw)

        c0 = None
        c1 = None
        if g is not None and len(g) >= 15:
            c0 = np.asarray(g, dtype=float)[:, :2].mean(axis=0)
        if b is not None and len(b) >= 15:
            c1 = np.asarray(b, dtype=float)[:, :2].mean(axis=0)

        if red_c is not None:
            centre = red_c
        elif c0 is not None and c1 is not None:
            centre = 0.5 * (c0 + c1)
        else:
            return None

        if c0 is not None and c1 is not None:
            a = c1 - c0
        elif c1 is not None:
            a = c1 - centre
        elif c0 is not None:
            a = centre - c0
        else:
            return None
        if float(np.linalg.norm(a)) < 1e-6:
            return None
        th = math.atan2(float(a[1]), float(a[0]))
        if red_yaw is not None:
            best_d = None
            best_c = th
            for k in range(4):
                cand = red_yaw + k * math.pi / 2.0
                d = abs(wrap_angle(cand - th))
                if best_d is None or d < best_d:
                    best_d = d
                    best_c = cand
            if best_d is not None and math.degrees(best_d) <= P["snap_max_deg"]:
                th = best_c
        u = np.array([math.cos(th), math.sin(th)])
        return {"centre": np.asarray(centre, dtype=float), "u": u,
                "det": (True, c0 is not None, c1 is not None)}

    def __call__(self, obs):
        step = int(obs.step)
        every = max(1, int(round(P["vision_every"])))
        if step < 4 or step % every == 0 or len(self._hist) == 0 and step % 2 == 0:
            est = self._estimate(obs)
            if est is not None:
                self._hist.append(est)
                self._det = list(est["det"])

        if len(self._hist) > 0:
            centre = np.median(np.array([e["centre"] for e in self._hist]), axis=0)
            usum = np.sum(np.array([e["u"] for e in self._hist]), axis=0)
            n = float(np.linalg.norm(usum))
            u = usum / n if n > 1e-6 else np.array([0.0, 1.0])
            det = self._det
        else:
            centre = np.array([0.0, 0.0])
            u = np.array([0.0, 1.0])
            det = [False, False, False]

        rad = P["handle_radius"]
        hz = P["handle_z"]
        h0 = np.array([centre[0] - rad * u[0], centre[1] - rad * u[1], hz])
        h1 = np.array([centre[0] + rad * u[0], centre[1] + rad * u[1], hz])

        feats = {
            "pot_pos": np.array([centre[0], centre[1], 0.87]),
            "pot_detected": bool(det[0]),
            "handle0_pos": h0,
            "handle0_detected": bool(det[1]),
            "handle1_pos": h1,
            "handle1_detected": bool(det[2]),
            "handle_axis": u.copy(),
            "vision_ok": len(self._hist) > 0,
            "eef_pos": _arr(obs.eef_pos, 3),
            "step": step,
        }
        arms = obs.arms
        for i in range(2):
            arm = arms[i]
            feats[f"arm{i}_pos"] = _arr(arm.eef_pos, 3)
            feats[f"arm{i}_quat"] = _arr(arm.eef_quat, 4)
            feats[f"arm{i}_grip"] = _arr(arm.gripper_qpos)
        return feats


class Controller:
    phase = "observe"

    def reset(self):
        self.phase = "observe"
        self._t = 0
        self._retries = 0
        self._gxy = [np.array([0.0, -0.155]), np.array([0.0, 0.155])]
        self._gz = P["handle_z"] + P["grasp_dz"]
        self._R = [None, None]
        self._zcmd = None
        self._lift_xy = [None, None]
        self._prev_q = [None, None]
        self._still = 0
        self._slip = 0
        self._retry_xy = [None, None]

    def _set_phase(self, p):
        self.phase = p
        self._t = 0

    def _latch(self, f):
        u = _arr(f["handle_axis"], 2)
        nu = float(np.linalg.norm(u))
        u = u / nu if nu > 1e-6 else np.array([0.0, 1.0])
        h0 = _arr(f["handle0_pos"], 3)
        h1 = _arr(f["handle1_pos"], 3)
        ro = P["radial_offset"]
        self._gxy = [h0[:2] - u * ro, h1[:2] + u * ro]
        self._gz = 0.5 * (h0[2] + h1[2]) + P["grasp_dz"]

        fa = _arr(finger_axis(0.0))
        off = math.atan2(float(fa[1]), float(fa[0]))
        th = math.atan2(float(u[1]), float(u[0]))
        for i in range(2):
            q = f[f"arm{i}_quat"]
            Rc = quat_to_matrix(q)
            ycur = float(gripper_yaw(q))
            d = wrap_angle(th - off - ycur)
            if d > math.pi / 2.0:
                d -= math.pi
            elif d < -math.pi / 2.0:
                d += math.pi
            Rdown = down_orientation(ycur)
            tilt = float(np.linalg.norm(rotation_vector(Rdown @ Rc.T)))
            if tilt < 0.3:
                self._R[i] = down_orientation(ycur + d)
            else:
                self._R[i] = yaw_matrix(d) @ Rc

    def _rot_err(self, f, i):
        if self._R[i] is None:
            return 0.0
        Rc = quat_to_matrix(f[f"arm{i}_quat"])
        return float(np.linalg.norm(rotation_vector(self._R[i] @ Rc.T)))

    def _arm_action(self, f, i, target, grip):
        p = f[f"arm{i}_pos"]
        dp = _arr(position_action(p, np.asarray(target, dtype=float), P["pos_gain"]), 3)
        if self._R[i] is not None:
            dr = _arr(orientation_action(f[f"arm{i}_quat"], self._R[i], P["rot_gain"]), 3)
        else:
            dr = np.zeros(3)
        return [float(v) for v in dp] + [float(v) for v in dr] + [float(grip)]

    def _both(self, f, targets, grip):
        return self._arm_action(f, 0, targets[0], grip) + self._arm_action(f, 1, targets[1], grip)

    def _q0(self, f, i):
        q = f[f"arm{i}_grip"]
        return float(q[0]) if len(q) > 0 else 0.0

    def _start_retry(self, f):
        self._retries += 1
        self._retry_xy = [_arr(f[f"arm{i}_pos"], 3)[:2].copy() for i in range(2)]
        self._set_phase("retry")

    def get_action(self, f):
        self._t += 1
        hold = [0.0] * 6

        if self.phase == "observe":
            ok = bool(f.get("handle0_detected")) and bool(f.get("handle1_detected"))
            n_obs = int(round(P["observe_steps"]))
            if (self._t >= n_obs and ok) or self._t >= n_obs + 10:
                self._latch(f)
                self._set_phase("align")
            else:
                return hold + [-1.0] + hold + [-1.0]

        if self.phase == "retry":
            tz = self._gz + P["pre_height"]
            targets = [np.array([self._retry_xy[i][0], self._retry_xy[i][1], tz]) for i in range(2)]
            act = self._both(f, targets, -1.0)
            if self._t >= int(round(P["retry_wait"])):
                self._latch(f)
                self._set_phase("align")
            return act

        if self.phase == "align":
            tz = self._gz + P["pre_height"]
            targets = [np.array([self._gxy[i][0], self._gxy[i][1], tz]) for i in range(2)]
            act = self._both(f, targets, -1.0)
            perr = [float(np.linalg.norm(f[f"arm{i}_pos"] - targets[i])) for i in range(2)]
            rerr = [self._rot_err(f, i) for i in range(2)]
            if (max(perr) < P["align_tol"] and max(rerr) < P["rot_tol"]) or \
                    self._t >= int(round(P["align_timeout"])):
                self._set_phase("descend")
            return act

        if self.phase == "descend":
            targets = [np.array([self._gxy[i][0], self._gxy[i][1], self._gz]) for i in range(2)]
            act = self._both(f, targets, -1.0)
            ok = True
            for i in range(2):
                p = f[f"arm{i}_pos"]
                if abs(float(p[2]) - self._gz) > P["grasp_tol"]:
                    ok = False
                if float(np.linalg.norm(p[:2] - targets[i][:2])) > P["grasp_tol"]:
                    ok = False
            if ok or self._t >= int(round(P["descend_timeout"])):
                self._prev_q = [None, None]
                self._still = 0
                self._set_phase("close")
            return act

        if self.phase == "close":
            targets = [np.array([self._gxy[i][0], self._gxy[i][1], self._gz]) for i in range(2)]
            act = self._both(f, targets, 1.0)
            q = [self._q0(f, i) for i in range(2)]
            if self._prev_q[0] is not None:
                moving = max(abs(q[i] - self._prev_q[i]) for i in range(2))
                self._still = self._still + 1 if moving < 0.003 else 0
            self._prev_q = q
            done_closing = (self._t >= int(round(P["close_min_steps"])) and self._still >= 2) or \
                self._t >= int(round(P["close_max_steps"]))
            if done_closing:
                missed = any(qi > P["miss_qpos"] for qi in q)
                if missed and self._retries < int(round(P["max_retries"])):
                    self._start_retry(f)
                    return self._both(f, targets, -1.0)
                self._lift_xy = [_arr(f[f"arm{i}_pos"], 3)[:2].copy() for i in range(2)]
                self._zcmd = 0.5 * (float(f["arm0_pos"][2]) + float(f["arm1_pos"][2]))
                self._slip = 0
                self._set_phase("lift")
            return act

        if self.phase in ("lift", "hold"):
            if self._zcmd is None:
                self._zcmd = 0.5 * (float(f["arm0_pos"][2]) + float(f["arm1_pos"][2]))
            if self._lift_xy[0] is None:
                self._lift_xy = [_arr(f[f"arm{i}_pos"], 3)[:2].copy() for i in range(2)]
            self._zcmd = min(self._zcmd + P["lift_rate"], P["lift_z"])
            targets = [np.array([self._lift_xy[i][0], self._lift_xy[i][1], self._zcmd])
                       for i in range(2)]
            act = self._both(f, targets, 1.0)
            q = [self._q0(f, i) for i in range(2)]
            if any(qi > P["miss_qpos"] + 0.01 for qi in q):
                self._slip += 1
            else:
                self._slip = 0
            if self._slip >= 4 and self._retries < int(round(P["max_retries"])):
                self._zcmd = None
                self._lift_xy = [None, None]
                self._start_retry(f)
                return act[:6] + [-1.0] + act[7:13] + [-1.0]
            if self.phase == "lift" and self._zcmd >= P["lift_z"] - 1e-9:
                self._set_phase("hold")
            return act

        return hold + [-1.0] + hold + [-1.0]
