"""
First attempt, written from the system prompt alone (no parent program, no episode feedback yet).

Approach: at the first frame the Vision back-projects the agentview RGB-D image, segments the two
black grips (hook frame and wrench) inside world boxes and fits each grip's centre and long axis
(PCA of its top face); the frame's post direction, its length and the side its arm lies on are
refined from its dark-wood pixels, the wrench's big-ring offset from its metal pixels.
The Controller is a phase machine: top-down grasp of the frame grip, lift, yaw then pitch 90 degrees
about the finger axis so the post hangs tip-down (hand pointing away from the robot), carry the tip
over the stand's hole, correct in-hand tilt and offset by fitting a 3D line to the frame's post pixels,
insert slowly, release and back off; then measure the standing frame's arm, top-down grasp the wrench
grip, turn the wrench upright (big ring up, gripper pointing along the arm), thread the ring over the
arm's hook end, lower it onto the arm, open and back away.
"""
import math
from collections import deque

import numpy as np
import cv2

from evo_aor.vision import (
    down_orientation,
    finger_axis,
    largest_component,
    orientation_action,
    position_action,
    quat_to_matrix,
    rotation_vector,
    top_face,
)

STRATEGY = ("top-down grasp of the frame grip, rotate it tip-down and insert it into the stand's hole "
            "with a vision-fitted post line correcting offset and tilt, then grasp the wrench, turn it "
            "upright and thread its big ring onto the frame's arm")

PARAMS = {
    "pos_gain": (20.0, 6.0, 35.0),            # action per metre, coarse moves
    "fine_gain": (14.0, 5.0, 30.0),           # action per metre, precise moves
    "rot_gain": (1.2, 0.4, 2.5),              # orientation_action gain
    "rot_rate": (0.07, 0.02, 0.15),           # rad per step of the orientation carrot
    "hover_dz": (0.08, 0.04, 0.16),           # hover height above a grip's top before descending
    "frame_grasp_depth": (0.012, 0.004, 0.022),  # eef below the frame grip's top face at grasp
    "tool_grasp_depth": (0.016, 0.006, 0.026),   # eef below the wrench grip's top face at grasp
    "close_steps": (16.0, 10.0, 30.0),
    "frame_lift_z": (1.22, 1.12, 1.30),       # frame grip centre height while rotating / carrying
    "grip_to_tip": (0.19, 0.16, 0.22),        # fallback distance grip centre -> tip end
    "tip_length": (0.045, 0.035, 0.055),      # metal tip beyond the visible wood
    "grip_to_corner": (0.029, 0.015, 0.045),  # grip centre -> corner (arm) along the post
    "arm_length": (0.091, 0.07, 0.10),
    "frame_app_yaw_deg": (0.0, -60.0, 60.0),  # world yaw the hand points along while inserting
    "arm_side": (1.0, -1.0, 1.0),             # fallback: arm along +(u x z) if >= 0
    "tip_hover_dz": (0.02, 0.008, 0.04),      # tip above the hole top while aligning
    "insert_rate": (0.004, 0.001, 0.008),     # m per step of the insertion carrot
    "insert_tip_z": (0.805, 0.80, 0.88),      # tip height where the insertion stops
    "vis_bias_gain": (0.35, 0.0, 1.0),        # filter gain of the visual tip-offset estimate
    "tilt_gain": (0.8, 0.0, 1.0),             # fraction of the measured post tilt corrected per round
    "align_tol": (0.0015, 0.0005, 0.004),
    "backoff": (0.10, 0.06, 0.16),
    "tool_carry_z": (1.22, 1.15, 1.28),       # eef height while carrying the upright wrench
    "ring_offset": (0.092, 0.08, 0.105),      # fallback grip centre -> big ring centre
    "hook_dz": (0.004, -0.004, 0.010),        # ring centre above the arm axis while threading
    "thread_start": (0.04, 0.02, 0.07),       # ring beyond the arm's end before threading
    "thread_depth": (0.045, 0.02, 0.075),     # ring distance from the post at release
    "thread_rate": (0.004, 0.002, 0.008),
    "hang_drop": (0.008, 0.0, 0.015),         # ring centre below the arm axis before opening
}
P = {name: spec[0] for name, spec in PARAMS.items()}

TABLE_Z = 0.80
HOLE_XY = np.array([-0.080, 0.045])
HOLE_TOP_Z = 0.96
STAND_POS = np.array([-0.08, 0.0, 0.88])
CAM_POS_DEFAULT = np.array([0.48, 0.25, 1.26])
FRAME_GRIP_NOM = np.array([-0.10, -0.265, 0.8125])
TOOL_GRIP_NOM = np.array([0.04, -0.20, 0.815])
ZAX = np.array([0.0, 0.0, 1.0])


def _unit(v):
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        return np.zeros_like(v)
    return v / n


U_NOM = _unit([0.095, 0.16])   # frame: grip -> tip
W_NOM = _unit([0.035, 0.085])  # wrench: grip -> big ring


def _rotmat(axis, ang):
    a = _unit(axis)
    if float(np.linalg.norm(a)) < 0.5 or abs(ang) < 1e-12:
        return np.eye(3)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(ang) * K + (1.0 - math.cos(ang)) * (K @ K)


def _rz(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _angle(v):
    return math.atan2(float(v[1]), float(v[0]))


def _perp(v2):
    # u x z for a horizontal direction u: (u_y, -u_x)
    return np.array([float(v2[1]), -float(v2[0])])


def _rot_between(Ra, Rb):
    E = np.asarray(Ra) @ np.asarray(Rb).T
    c = (float(np.trace(E)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def _fallback_init():
    side = 1.0 if P["arm_side"] >= 0 else -1.0
    return {
        "frame_ok": False, "frame_grip": FRAME_GRIP_NOM.copy(), "frame_top": 0.825,
        "frame_u": U_NOM.copy(), "frame_u3": np.array([U_NOM[0], U_NOM[1], 0.0]),
        "frame_side": side, "frame_side_measured": False, "frame_d_gt": P["grip_to_tip"],
        "tool_ok": False, "tool_grip": TOOL_GRIP_NOM.copy(), "tool_top": 0.83,
        "tool_w": W_NOM.copy(), "tool_ring_d": P["ring_offset"],
    }


class Vision:
    def reset(self, camera):
        self.camera = camera
        self._obs = None
        self._cloud = None
        self.init = None
        self._tries = 0
        self.cam_pos = CAM_POS_DEFAULT.copy()
        try:
            T = np.asarray(camera.T_cam_to_world, dtype=float)
            if T.shape[0] >= 3 and T.shape[1] >= 4:
                self.cam_pos = T[:3, 3].copy()
        except Exception:
            self.cam_pos = CAM_POS_DEFAULT.copy()

    def __call__(self, obs):
        self._obs = obs
        self._cloud = None
        if self.init is None:
            self._tries += 1
            det = None
            try:
                det = self._detect_initial()
            except Exception:
                det = None
            if det is not None and ((det["frame_ok"] and det["tool_ok"]) or self._tries >= 3):
                self.init = det
            elif det is None and self._tries >= 3:
                self.init = _fallback_init()
        init = self.init
        feats = {
            "eef_pos": np.asarray(obs.eef_pos, dtype=float),
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": obs.step,
            "vision": self,
            "init": init,
            "stand_pos": STAND_POS.copy(),
            "stand_detected": True,
        }
        if init is not None:
            feats["frame_pos"] = np.asarray(init["frame_grip"], dtype=float).copy()
            feats["frame_detected"] = bool(init["frame_ok"])
            feats["tool_pos"] = np.asarray(init["tool_grip"], dtype=float).copy()
            feats["tool_detected"] = bool(init["tool_ok"])
        else:
            feats["frame_pos"] = FRAME_GRIP_NOM.copy()
            feats["frame_detected"] = False
            feats["tool_pos"] = TOOL_GRIP_NOM.copy()
            feats["tool_detected"] = False
        return feats

    # ---------------------------------------------------------------- image -> point cloud + masks
    def _prepare(self):
        if self._cloud is not None:
            return self._cloud
        obs = self._obs
        rgb = np.asarray(obs.rgb)
        if rgb.dtype != np.uint8:
            rgb = np.clip(rgb, 0, 255).astype(np.uint8)
        rgb = np.ascontiguousarray(rgb[..., :3])
        H, W = rgb.shape[0], rgb.shape[1]
        depth = np.asarray(obs.depth, dtype=np.float64).reshape(H, W)
        cam = obs.camera if obs.camera is not None else self.camera
        rr, cc = np.mgrid[0:H, 0:W]
        pts = np.asarray(cam.backproject(rr.ravel(), cc.ravel(), depth.ravel()),
                         dtype=float).reshape(H, W, 3)
        valid = (depth > 0.05) & (depth < 3.0) & np.all(np.isfinite(pts), axis=2)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        h = hsv[..., 0].astype(np.int32)
        s = hsv[..., 1].astype(np.int32)
        v = hsv[..., 2].astype(np.int32)
        self._cloud = {
            "pts": pts,
            "valid": valid,
            "black": valid & (v < 60) & (s < 95),
            "brown": valid & (h >= 4) & (h <= 30) & (s >= 55) & (v >= 22) & (v <= 130),
            "metal": valid & (s < 45) & (v >= 60) & (v <= 235),
        }
        return self._cloud

    def _box(self, mask, lo, hi):
        pts = self._cloud["pts"]
        m = mask.copy()
        for i in range(3):
            m &= (pts[..., i] > lo[i]) & (pts[..., i] < hi[i])
        return m

    def _grip_pose(self, mask, axis_nom, half):
        if int(mask.sum()) < 15:
            return None
        blob = largest_component(mask, min_area=15)
        if blob is None:
            return None
        blob = np.asarray(blob).astype(bool)
        if blob.shape != mask.shape:
            blob = mask
        pts = self._cloud["pts"][blob]
        if len(pts) < 10:
            return None
        top, face = top_face(pts, tolerance=0.006)
        if face is None:
            face = pts
        face = np.asarray(face, dtype=float).reshape(-1, 3)
        if len(face) < 8:
            face = pts
        top = float(top)
        c = face[:, :2].mean(axis=0)
        X = face[:, :2] - c
        C = X.T @ X / max(len(X), 1)
        evals, evecs = np.linalg.eigh(C)
        axis = np.array(axis_nom, dtype=float)
        if evals[1] > 2.0 * max(evals[0], 1e-12):
            e1 = evecs[:, 1]
            if float(e1 @ axis_nom) < 0:
                e1 = -e1
            if float(e1 @ axis_nom) > math.cos(math.radians(35.0)):
                axis = _unit(e1)
        return {"center": np.array([c[0], c[1], top - half]), "top": top, "axis": axis,
                "n": int(len(pts))}

    def _detect_initial(self):
        cl = self._prepare()
        pts = cl["pts"]
        # ---- hook frame: black grip block, then the dark-wood post
        fm = self._box(cl["black"], (-0.22, -0.40, 0.795), (-0.035, -0.17, 0.87))
        fg = self._grip_pose(fm, U_NOM, 0.0125)
        frame_ok = fg is not None
        if fg is None:
            fg = {"center": FRAME_GRIP_NOM.copy(), "top": 0.825, "axis": U_NOM.copy(), "n": 0}
        g = fg["center"]
        u = _unit(fg["axis"])
        uz = 0.0
        d_gt = P["grip_to_tip"]
        side = 1.0 if P["arm_side"] >= 0 else -1.0
        side_meas = False
        bm = self._box(cl["brown"], (-0.28, -0.45, 0.801), (0.12, -0.075, 0.85))
        B = pts[bm]
        if len(B) >= 15:
            rel = B[:, :2] - g[:2]
            t = rel @ u
            s = rel @ _perp(u)
            sel = (t > 0.045) & (t < 0.26) & (np.abs(s) < 0.03)
            if int(sel.sum()) >= 12:
                Q = B[sel]
                q2 = Q[:, :2]
                qm = q2.mean(axis=0)
                C = (q2 - qm).T @ (q2 - qm) / len(q2)
                ev, evec = np.linalg.eigh(C)
                d1 = evec[:, 1]
                if float(d1 @ u) < 0:
                    d1 = -d1
                if ev[1] > 20.0 * max(ev[0], 1e-12) and float(d1 @ u) > math.cos(math.radians(20.0)):
                    u = _unit(d1)
                tt = (q2 - g[:2]) @ u
                if float(tt.max() - tt.min()) > 0.04:
                    uz = float(np.clip(np.polyfit(tt, Q[:, 2], 1)[0], -0.15, 0.15))
                cand = float(np.percentile(tt, 97)) + P["tip_length"]
                if 0.15 < cand < 0.23:
                    d_gt = cand
            corner = g[:2] - u * P["grip_to_corner"]
            rel2 = B[:, :2] - corner
            t2 = rel2 @ u
            s2 = rel2 @ _perp(u)
            near = np.abs(t2) < 0.015
            n_plus = int((near & (s2 > 0.025) & (s2 < 0.11)).sum())
            n_minus = int((near & (s2 < -0.025) & (s2 > -0.11)).sum())
            if n_plus >= n_minus + 6:
                side, side_meas = 1.0, True
            elif n_minus >= n_plus + 6:
                side, side_meas = -1.0, True
        u3 = _unit(np.array([u[0], u[1], uz]))
        # ---- wrench: black grip block, then its big ring (metal)
        tm = self._box(cl["black"], (-0.035, -0.33, 0.795), (0.15, -0.08, 0.87))
        tg = self._grip_pose(tm, W_NOM, 0.015)
        tool_ok = tg is not None
        if tg is None:
            tg = {"center": TOOL_GRIP_NOM.copy(), "top": 0.83, "axis": W_NOM.copy(), "n": 0}
        g2 = tg["center"]
        w = _unit(tg["axis"])
        ring_d = P["ring_offset"]
        pred = g2[:2] + w * ring_d
        mm = self._box(cl["metal"], (pred[0] - 0.03, pred[1] - 0.03, 0.8035),
                       (pred[0] + 0.03, pred[1] + 0.03, 0.87))
        M = pts[mm]
        if len(M) >= 10:
            dd = np.linalg.norm(M[:, :2] - pred, axis=1)
            M = M[dd < 0.022]
            if len(M) >= 10:
                ring = M[:, :2].mean(axis=0)
                vec = ring - g2[:2]
                L = float(np.linalg.norm(vec)) + 0.002
                if 0.075 < L < 0.11 and float(_unit(vec) @ w) > math.cos(math.radians(12.0)):
                    w = _unit(vec)
                    ring_d = L
        return {
            "frame_ok": frame_ok, "frame_grip": g, "frame_top": float(fg["top"]),
            "frame_u": u, "frame_u3": u3, "frame_side": side, "frame_side_measured": side_meas,
            "frame_d_gt": float(d_gt),
            "tool_ok": tool_ok, "tool_grip": g2, "tool_top": float(tg["top"]),
            "tool_w": w, "tool_ring_d": float(ring_d),
        }

    # ---------------------------------------------------------------- measurements on request
    def measure_post(self, axis_xy, z_lo, z_hi, radius=0.045):
        """Line x(z), y(z) through the frame's dark-wood post pixels in a vertical cylinder."""
        if z_hi - z_lo < 0.02:
            return None
        cl = self._prepare()
        pts = cl["pts"]
        dx = pts[..., 0] - axis_xy[0]
        dy = pts[..., 1] - axis_xy[1]
        m = (cl["brown"] & (pts[..., 2] > z_lo) & (pts[..., 2] < z_hi)
             & (dx * dx + dy * dy < radius * radius))
        Q = pts[m]
        if len(Q) < 12:
            return None
        px = py = None
        zc = 0.0
        for _ in range(3):
            z = Q[:, 2]
            zc = float(z.mean())
            if float(z.max() - z.min()) < 0.025:
                return None
            px = np.polyfit(z - zc, Q[:, 0], 1)
            py = np.polyfit(z - zc, Q[:, 1], 1)
            r = np.hypot(Q[:, 0] - np.polyval(px, z - zc), Q[:, 1] - np.polyval(py, z - zc))
            keep = r < max(0.005, 2.5 * float(np.median(r)))
            if int(keep.sum()) < 12:
                return None
            if bool(keep.all()):
                break
            Q = Q[keep]
        z = Q[:, 2]
        zc = float(z.mean())
        px = np.polyfit(z - zc, Q[:, 0], 1)
        py = np.polyfit(z - zc, Q[:, 1], 1)
        x0, y0 = float(px[1]), float(py[1])
        hc = _unit(self.cam_pos[:2] - np.array([x0, y0]))
        x0 -= 0.003 * float(hc[0])   # visible faces lie on the camera's side of the axis
        y0 -= 0.003 * float(hc[1])
        return {"x0": x0, "y0": y0, "kx": float(px[0]), "ky": float(py[0]), "zc": zc,
                "n": int(len(Q)), "span": float(z.max() - z.min())}

    def measure_arm(self, post_xy, z_lo, z_hi, dir_hint):
        """Direction, lateral offset and height of the standing frame's arm."""
        cl = self._prepare()
        pts = cl["pts"]
        post_xy = np.asarray(post_xy, dtype=float)
        dx = pts[..., 0] - post_xy[0]
        dy = pts[..., 1] - post_xy[1]
        r2 = dx * dx + dy * dy
        m = (cl["brown"] & (pts[..., 2] > z_lo) & (pts[..., 2] < z_hi)
             & (r2 > 0.02 ** 2) & (r2 < 0.12 ** 2))
        Q = pts[m]
        if len(Q) < 10:
            return None
        rel = Q[:, :2] - post_xy[None, :]
        d = np.linalg.norm(rel, axis=1)
        dirv = _unit((rel / d[:, None]).mean(axis=0))
        if float(dirv @ _unit(dir_hint)) < math.cos(math.radians(40.0)):
            return None
        qm = rel.mean(axis=0)
        C = (rel - qm).T @ (rel - qm) / len(rel)
        ev, evec = np.linalg.eigh(C)
        if ev[1] > 10.0 * max(ev[0], 1e-12):
            e1 = evec[:, 1]
            if float(e1 @ dirv) < 0:
                e1 = -e1
            if float(e1 @ dirv) > math.cos(math.radians(20.0)):
                dirv = _unit(e1)
        n = np.array([-dirv[1], dirv[0]])
        lat = float(np.median(rel @ n))
        hc = _unit(self.cam_pos[:2] - post_xy)
        lat -= 0.0015 * float(hc @ n)
        along = rel @ dirv
        z = Q[:, 2]
        kz = 0.0
        inner = along < 0.08
        if int(inner.sum()) >= 8 and float(along[inner].max() - along[inner].min()) > 0.03:
            kz = float(np.clip(np.polyfit(along[inner], z[inner], 1)[0], -0.1, 0.1))
        zsel = z[inner] if int(inner.sum()) >= 8 else z
        asel = along[inner] if int(inner.sum()) >= 8 else along
        z0 = float(np.median(zsel) - kz * np.median(asel)) - 0.0025
        return {"dir": dirv, "lat": lat, "z0": z0, "kz": kz, "n": int(len(Q))}


class Controller:
    phase = "start"

    def reset(self):
        self.phase = "start"
        self.t = 0
        self.n = 0
        self.R_cmd = None
        self.R_goal = None
        self.segments = []
        self.p_target = None
        self.gain = P["pos_gain"]
        self.grip = -1.0
        self.fp = None
        self.tp = None
        self.arm = None
        self.init = None
        self.vision = None
        self.bias = np.zeros(2)
        self.extra = np.zeros(2)
        self.tilt_rounds = 0
        self.tilt_buf = []
        self.tilt_wait = 0
        self.good = 0
        self.retries = 0
        self.zhist = deque(maxlen=40)
        self.z_carrot = None
        self.hold = None
        self.up_xy = None
        self.arm_buf = []
        self.d_thread = None
        self.started_yaw = False

    # ---------------------------------------------------------------- helpers
    def _set_phase(self, name):
        self.phase = name
        self.t = -1          # incremented to 0 after this step
        self.zhist.clear()

    def _push(self, axis, ang):
        self.segments.append((np.asarray(axis, dtype=float), float(ang)))
        self.R_goal = _rotmat(axis, ang) @ self.R_goal

    def _set_goal(self, Rg):
        self.segments = []
        self.R_goal = np.asarray(Rg, dtype=float).copy()

    def _advance_rotation(self):
        rate = P["rot_rate"]
        if self.segments:
            axis, remaining = self.segments[0]
            step = math.copysign(min(rate, abs(remaining)), remaining)
            self.R_cmd = _rotmat(axis, step) @ self.R_cmd
            remaining -= step
            if abs(remaining) < 1e-9:
                self.segments.pop(0)
            else:
                self.segments[0] = (axis, remaining)
        else:
            E = self.R_goal @ self.R_cmd.T
            rv = np.asarray(rotation_vector(E), dtype=float).ravel()
            ang = float(np.linalg.norm(rv))
            if ang > 1e-9:
                self.R_cmd = _rotmat(rv / ang, min(rate, ang)) @ self.R_cmd
        U, _, Vt = np.linalg.svd(self.R_cmd)
        self.R_cmd = U @ Vt

    def _pred(self, p0, e0, R0):
        return self.eef + (self.R @ R0.T) @ (p0 - e0)

    def _eef_for(self, p0, e0, R0, target, Rm):
        return np.asarray(target, dtype=float) - (Rm @ R0.T) @ (p0 - e0)

    def _pos_err(self):
        return float(np.linalg.norm(self.p_target - self.eef))

    def _rot_err(self):
        return _rot_between(self.R_goal, self.R)

    def _down_yaw(self, finger_dir):
        fa = np.asarray(finger_axis(0.0), dtype=float).ravel()
        off = math.atan2(fa[1], fa[0])
        base = _angle(finger_dir) - off
        best = None
        for k in range(-2, 3):
            y = base + k * math.pi
            Rg = np.asarray(down_orientation(y), dtype=float)
            ang = _rot_between(Rg, self.R)
            if best is None or ang < best[0] - 1e-9:
                best = (ang, y, Rg)
        return best[1], best[2]

    # ---------------------------------------------------------------- main
    def get_action(self, features):
        f = features
        eef = np.asarray(f["eef_pos"], dtype=float).ravel()[:3]
        q = np.asarray(f["eef_quat"], dtype=float).ravel()[:4]
        R = np.asarray(quat_to_matrix(q), dtype=float)
        self.eef, self.q, self.R = eef, q, R
        self.vision = f.get("vision")
        if f.get("init") is not None:
            self.init = f.get("init")
        self.n += 1
        if self.R_cmd is None:
            self.R_cmd = R.copy()
            self.R_goal = R.copy()
        if self.p_target is None:
            self.p_target = eef.copy()
        handlers = {
            "start": self._ph_start,
            "f_hover": self._ph_f_hover,
            "f_descend": self._ph_f_descend,
            "f_close": self._ph_f_close,
            "f_lift": self._ph_f_lift,
            "f_transit": self._ph_f_transit,
            "f_align": self._ph_f_align,
            "f_insert": self._ph_f_insert,
            "f_retry": self._ph_f_retry,
            "f_release": self._ph_f_release,
            "f_back": self._ph_f_back,
            "f_up": self._ph_f_up,
            "t_transit": self._ph_t_transit,
            "t_hover": self._ph_t_hover,
            "t_descend": self._ph_t_descend,
            "t_close": self._ph_t_close,
            "t_lift": self._ph_t_lift,
            "t_transit2": self._ph_t_transit2,
            "t_lower": self._ph_t_lower,
            "t_thread": self._ph_t_thread,
            "t_drop": self._ph_t_drop,
            "t_release": self._ph_t_release,
            "t_retreat": self._ph_t_retreat,
            "t_away": self._ph_t_away,
            "idle": self._ph_idle,
        }
        h = handlers.get(self.phase)
        if h is not None:
            try:
                h()
            except Exception:
                pass
        self.t += 1
        self._advance_rotation()
        pos = np.asarray(position_action(eef, self.p_target, self.gain), dtype=float).ravel()
        rot = np.asarray(orientation_action(q, self.R_cmd, P["rot_gain"]), dtype=float).ravel()
        return [float(pos[0]), float(pos[1]), float(pos[2]),
                float(rot[0]), float(rot[1]), float(rot[2]), float(self.grip)]

    # ---------------------------------------------------------------- frame phases
    def _ph_start(self):
        self.grip = -1.0
        self.p_target = self.eef.copy()
        init = self.init
        if init is None:
            if self.t < 6:
                return
            init = _fallback_init()
            self.init = init
        g = np.asarray(init["frame_grip"], dtype=float)
        u = _unit(np.asarray(init["frame_u"], dtype=float)[:2])
        u3 = _unit(np.asarray(init["frame_u3"], dtype=float))
        side = 1.0 if float(init["frame_side"]) >= 0 else -1.0
        bp = _perp(u)
        _, Rg = self._down_yaw(bp)
        top = float(init["frame_top"])
        z_grasp = max(top - P["frame_grasp_depth"], TABLE_Z + 0.011)
        self.fp = {"g": g, "u": u, "u3": u3, "side": side, "bp": bp, "b_arm": side * bp,
                   "d_gt": float(init["frame_d_gt"]), "top": top, "z_grasp": z_grasp,
                   "hover": np.array([g[0], g[1], top + P["hover_dz"]])}
        self._set_goal(Rg)
        self._set_phase("f_hover")

    def _ph_f_hover(self):
        fp = self.fp
        self.grip = -1.0
        self.gain = P["pos_gain"]
        self.p_target = fp["hover"].copy()
        if (self.t > 4 and self._pos_err() < 0.01 and self._rot_err() < 0.05
                and not self.segments) or self.t > 120:
            self._set_phase("f_descend")

    def _ph_f_descend(self):
        fp = self.fp
        self.grip = -1.0
        self.gain = P["fine_gain"]
        self.p_target = np.array([fp["g"][0], fp["g"][1], fp["z_grasp"]])
        self.zhist.append(self.eef[2])
        stalled = (len(self.zhist) >= 6 and self.t > 10
                   and abs(self.zhist[-6] - self.eef[2]) < 0.001)
        if self._pos_err() < 0.004 or (stalled and self._pos_err() < 0.02) or self.t > 60:
            self._set_phase("f_close")

    def _ph_f_close(self):
        self.grip = 1.0
        if self.t >= int(round(P["close_steps"])):
            self._record_frame_grasp()
            self._set_phase("f_lift")

    def _record_frame_grasp(self):
        fp = self.fp
        e0 = self.eef.copy()
        R0 = self.R.copy()
        g = fp["g"]
        u = fp["u"]
        gxy = e0[:2] + u * float((g[:2] - e0[:2]) @ u)   # the fingers centre the grip across u
        g0 = np.array([gxy[0], gxy[1], g[2]])
        u3 = fp["u3"]
        app_yaw = math.radians(P["frame_app_yaw_deg"])
        arm_yaw = app_yaw + fp["side"] * math.pi / 2.0
        psi = _wrap(arm_yaw - _angle(fp["b_arm"]))
        a3 = _rz(psi) @ np.array([fp["b_arm"][0], fp["b_arm"][1], 0.0])
        fp.update({"e0": e0, "R0": R0, "g0": g0,
                   "tip0": g0 + u3 * fp["d_gt"],
                   "corner0": g0 - u3 * P["grip_to_corner"],
                   "psi": psi, "a_f": _unit(a3[:2])})
        self.R_cmd = R0.copy()
        self._set_goal(R0.copy())
        self.started_yaw = False

    def _push_frame_pitch(self):
        fp = self.fp
        u3y = _rz(fp["psi"]) @ fp["u3"]
        axis = np.cross(u3y, -ZAX)
        if float(np.linalg.norm(axis)) < 1e-6:
            return
        ang = math.acos(max(-1.0, min(1.0, float(-u3y[2]))))
        self._push(axis, ang)

    def _ph_f_lift(self):
        fp = self.fp
        self.grip = 1.0
        self.gain = P["pos_gain"]
        z_lift = P["frame_lift_z"] + (fp["e0"][2] - fp["g0"][2])
        self.p_target = np.array([fp["e0"][0], fp["e0"][1], z_lift])
        if not self.started_yaw and self.eef[2] > fp["e0"][2] + 0.12:
            self._push(ZAX, fp["psi"])
            self.started_yaw = True
        if self.started_yaw and not self.segments and abs(self.eef[2] - z_lift) < 0.02:
            self._push_frame_pitch()
            self._set_phase("f_transit")
        elif self.t > 160:
            if not self.started_yaw:
                self._push(ZAX, fp["psi"])
                self.started_yaw = True
            self._push_frame_pitch()
            self._set_phase("f_transit")

    def _ph_f_transit(self):
        fp = self.fp
        self.grip = 1.0
        self.gain = P["pos_gain"]
        T = np.array([HOLE_XY[0], HOLE_XY[1], HOLE_TOP_Z + P["tip_hover_dz"] + 0.03])
        self.p_target = self._eef_for(fp["tip0"], fp["e0"], fp["R0"], T, self.R_goal)
        if (not self.segments and self._pos_err() < 0.01 and self._rot_err() < 0.06) or self.t > 120:
            self.tilt_rounds = 0
            self.tilt_buf = []
            self.tilt_wait = 6
            self.good = 0
            self._set_phase("f_align")

    def _measure_tip(self, update=True):
        fp = self.fp
        if self.vision is None:
            return None
        tip_now = self._pred(fp["tip0"], fp["e0"], fp["R0"])
        g_now = self._pred(fp["g0"], fp["e0"], fp["R0"])
        z_lo = max(HOLE_TOP_Z + 0.008, tip_now[2] + P["tip_length"] + 0.004)
        z_hi = g_now[2] - 0.045
        try:
            m = self.vision.measure_post(tip_now[:2] + self.bias, z_lo, z_hi, 0.045)
        except Exception:
            m = None
        if m is None:
            return None
        mx = m["x0"] + m["kx"] * (tip_now[2] - m["zc"])
        my = m["y0"] + m["ky"] * (tip_now[2] - m["zc"])
        b = np.array([mx, my]) - tip_now[:2]
        if float(np.linalg.norm(b)) > 0.04:
            return None
        if update:
            a = P["vis_bias_gain"]
            self.bias = (1.0 - a) * self.bias + a * b
        return m

    def _frame_timeout(self):
        if self.n > 440:
            self._set_phase("f_release")
            return True
        return False

    def _ph_f_align(self):
        fp = self.fp
        self.grip = 1.0
        self.gain = P["fine_gain"]
        if self._frame_timeout():
            return
        T = np.array([HOLE_XY[0], HOLE_XY[1], HOLE_TOP_Z + P["tip_hover_dz"]])
        meas = self._measure_tip(update=True)
        tgt = self._eef_for(fp["tip0"], fp["e0"], fp["R0"], T, self.R_goal)
        tgt[:2] -= self.bias + self.extra
        self.p_target = tgt
        if (meas is not None and meas["span"] > 0.05 and self.t >= self.tilt_wait
                and not self.segments):
            self.tilt_buf.append((meas["kx"], meas["ky"]))
        if self.tilt_rounds < 3 and len(self.tilt_buf) >= 3 and not self.segments:
            k = np.mean(np.array(self.tilt_buf[-3:]), axis=0)
            th = math.atan(math.hypot(float(k[0]), float(k[1])))
            self.tilt_buf = []
            if th > math.radians(0.4):
                v = _unit(np.array([-k[0], -k[1], -1.0]))
                axis = np.cross(v, -ZAX)
                ang = min(th, math.radians(8.0)) * P["tilt_gain"]
                if ang > 1e-4 and float(np.linalg.norm(axis)) > 1e-9:
                    self._push(axis, ang)
                self.tilt_rounds += 1
                self.tilt_wait = self.t + 10
            else:
                self.tilt_rounds = 99
        tilt_done = self.tilt_rounds >= 3 or self.t > 50
        tip_now = self._pred(fp["tip0"], fp["e0"], fp["R0"])
        err = float(np.linalg.norm(tip_now[:2] + self.bias - (T[:2] - self.extra)))
        ok = err < P["align_tol"] and abs(tip_now[2] - T[2]) < 0.004 and not self.segments
        self.good = self.good + 1 if ok else 0
        if tilt_done and (self.good >= 3 or self.t > 90):
            self.z_carrot = None
            self._set_phase("f_insert")

    def _ph_f_insert(self):
        fp = self.fp
        self.grip = 1.0
        self.gain = P["fine_gain"]
        if self._frame_timeout():
            return
        tip_now = self._pred(fp["tip0"], fp["e0"], fp["R0"])
        if tip_now[2] > HOLE_TOP_Z - 0.003:
            self._measure_tip(update=True)
        T = np.array([HOLE_XY[0], HOLE_XY[1], P["insert_tip_z"]])
        final = self._eef_for(fp["tip0"], fp["e0"], fp["R0"], T, self.R_goal)
        if self.z_carrot is None:
            self.z_carrot = float(self.eef[2])
        self.z_carrot = max(self.z_carrot - P["insert_rate"], float(final[2]) - 0.01)
        tgt = final.copy()
        tgt[:2] -= self.bias + self.extra
        tgt[2] = self.z_carrot
        self.p_target = tgt
        self.zhist.append(float(self.eef[2]))
        if tip_now[2] <= P["insert_tip_z"] + 0.004:
            self._set_phase("f_release")
            return
        if len(self.zhist) >= 10 and self.t > 12:
            moved = self.zhist[-10] - float(self.eef[2])
            if moved < 0.0015 and float(self.eef[2]) - self.z_carrot > 0.008:
                if tip_now[2] > HOLE_TOP_Z - 0.012 and self.retries < 5 and self.n < 420:
                    self._set_phase("f_retry")
                else:
                    self._set_phase("f_release")
                return
        if self.t > 120:
            self._set_phase("f_release")

    def _ph_f_retry(self):
        fp = self.fp
        self.grip = 1.0
        self.gain = P["fine_gain"]
        if self._frame_timeout():
            return
        offs = [(0.0025, 0.0), (0.0, 0.0025), (-0.0025, 0.0), (0.0, -0.0025),
                (0.004, 0.004), (-0.004, -0.004)]
        if self.t == 0:
            self.retries += 1
            self.extra = np.array(offs[(self.retries - 1) % len(offs)], dtype=float)
        T = np.array([HOLE_XY[0], HOLE_XY[1], HOLE_TOP_Z + P["tip_hover_dz"]])
        tgt = self._eef_for(fp["tip0"], fp["e0"], fp["R0"], T, self.R_goal)
        tgt[:2] -= self.bias + self.extra
        self.p_target = tgt
        if (self.t > 8 and self._pos_err() < 0.004) or self.t > 30:
            self.good = 0
            self.tilt_rounds = 99
            self._set_phase("f_align")

    def _ph_f_release(self):
        fp = self.fp
        if self.t == 0 or self.hold is None:
            self.hold = self.eef.copy()
            fp["corner_rel"] = self._pred(fp["corner0"], fp["e0"], fp["R0"])
            fp["app"] = (self.R_cmd @ fp["R0"].T) @ np.array([0.0, 0.0, -1.0])
        self.grip = -1.0
        self.gain = P["fine_gain"]
        self.p_target = self.hold.copy()
        if self.t >= 12:
            self._set_phase("f_back")

    def _ph_f_back(self):
        fp = self.fp
        self.grip = -1.0
        self.gain = P["pos_gain"]
        app = np.array(fp["app"], dtype=float)
        app[2] = 0.0
        app = _unit(app)
        if float(np.linalg.norm(app)) < 0.5:
            app = np.array([1.0, 0.0, 0.0])
        self.p_target = self.hold - app * P["backoff"]
        if self._pos_err() < 0.015 or self.t > 40:
            self._set_phase("f_up")

    def _ph_f_up(self):
        fp = self.fp
        self.grip = -1.0
        self.gain = P["pos_gain"]
        if self.t == 0 or self.up_xy is None:
            self.up_xy = self.eef[:2].copy()
            self._plan_tool_grasp()
            self.arm_buf = []
        self.p_target = np.array([self.up_xy[0], self.up_xy[1], max(1.17, float(self.hold[2]))])
        if self.eef[2] > fp["corner_rel"][2] + 0.06 and len(self.arm_buf) < 3 and self.t > 3:
            m = None
            if self.vision is not None:
                zc = float(fp["corner_rel"][2])
                try:
                    m = self.vision.measure_arm(HOLE_XY, zc - 0.035, zc + 0.035, fp["a_f"])
                except Exception:
                    m = None
            if m is not None:
                self.arm_buf.append(m)
        if (len(self.arm_buf) >= 3 or self.t > 40) and self._pos_err() < 0.03:
            self._finalize_arm()
            self._set_phase("t_transit")
        elif self.t > 80:
            self._finalize_arm()
            self._set_phase("t_transit")

    def _finalize_arm(self):
        fp = self.fp
        a = _unit(np.asarray(fp.get("a_f", np.array([0.0, 1.0])), dtype=float))
        o = HOLE_XY.copy()
        z0 = float(fp["corner_rel"][2]) if "corner_rel" in fp else 1.03
        kz = 0.0
        if self.arm_buf:
            a_m = _unit(np.mean(np.array([m["dir"] for m in self.arm_buf]), axis=0))
            if float(a_m @ a) > math.cos(math.radians(35.0)):
                a = a_m
                lat = float(np.median([m["lat"] for m in self.arm_buf]))
                if abs(lat) < 0.015:
                    o = HOLE_XY + np.array([-a[1], a[0]]) * lat
                z0m = float(np.median([m["z0"] for m in self.arm_buf]))
                if abs(z0m - z0) < 0.05:
                    z0 = z0m
                kz = float(np.clip(np.median([m["kz"] for m in self.arm_buf]), -0.1, 0.1))
        self.arm = {"a": a, "o": o, "z0": z0, "kz": kz}

    # ---------------------------------------------------------------- wrench phases
    def _plan_tool_grasp(self):
        init = self.init if self.init is not None else _fallback_init()
        g = np.asarray(init["tool_grip"], dtype=float)
        w = _unit(np.asarray(init["tool_w"], dtype=float)[:2])
        top = float(init["tool_top"])
        _, Rg = self._down_yaw(_perp(w))
        self._set_goal(Rg)
        self.tp = {"g": g, "w": w, "top": top, "ring_d": float(init["tool_ring_d"]),
                   "z_grasp": max(top - P["tool_grasp_depth"], TABLE_Z + 0.011),
                   "hover": np.array([g[0], g[1], top + P["hover_dz"]])}

    def _ph_t_transit(self):
        tp = self.tp
        self.grip = -1.0
        self.gain = P["pos_gain"]
        self.p_target = np.array([tp["g"][0], tp["g"][1], max(1.12, float(tp["hover"][2]))])
        if float(np.linalg.norm(self.eef[:2] - tp["g"][:2])) < 0.02 or self.t > 100:
            self._set_phase("t_hover")

    def _ph_t_hover(self):
        tp = self.tp
        self.grip = -1.0
        self.gain = P["pos_gain"]
        self.p_target = tp["hover"].copy()
        if (self.t > 4 and self._pos_err() < 0.01 and self._rot_err() < 0.05
                and not self.segments) or self.t > 80:
            self._set_phase("t_descend")

    def _ph_t_descend(self):
        tp = self.tp
        self.grip = -1.0
        self.gain = P["fine_gain"]
        self.p_target = np.array([tp["g"][0], tp["g"][1], tp["z_grasp"]])
        self.zhist.append(self.eef[2])
        stalled = (len(self.zhist) >= 6 and self.t > 10
                   and abs(self.zhist[-6] - self.eef[2]) < 0.001)
        if self._pos_err() < 0.004 or (stalled and self._pos_err() < 0.02) or self.t > 60:
            self._set_phase("t_close")

    def _ph_t_close(self):
        self.grip = 1.0
        if self.t >= int(round(P["close_steps"])):
            self._record_tool_grasp()
            self._set_phase("t_lift")

    def _record_tool_grasp(self):
        tp = self.tp
        if self.arm is None:
            self.arm = {"a": np.array([0.0, 1.0]), "o": HOLE_XY.copy(), "z0": 1.03, "kz": 0.0}
        e1 = self.eef.copy()
        R1 = self.R.copy()
        g = tp["g"]
        w = tp["w"]
        gxy = e1[:2] + w * float((g[:2] - e1[:2]) @ w)
        g1 = np.array([gxy[0], gxy[1], g[2]])
        ring1 = g1 + np.array([w[0], w[1], 0.0]) * tp["ring_d"]
        a = self.arm["a"]
        psi = _wrap(_angle(-a) - _angle(w))
        w_after = _rz(psi) @ np.array([w[0], w[1], 0.0])
        tp.update({"e1": e1, "R1": R1, "g1": g1, "ring1": ring1, "psi": psi,
                   "pitch_axis": np.cross(w_after, ZAX)})
        self.R_cmd = R1.copy()
        self._set_goal(R1.copy())
        self.started_yaw = False

    def _ph_t_lift(self):
        tp = self.tp
        self.grip = 1.0
        self.gain = P["pos_gain"]
        zc = P["tool_carry_z"]
        self.p_target = np.array([tp["e1"][0], tp["e1"][1], zc])
        if not self.started_yaw and self.eef[2] > tp["e1"][2] + 0.12:
            self._push(ZAX, tp["psi"])
            self.started_yaw = True
        if self.started_yaw and not self.segments and abs(self.eef[2] - zc) < 0.03:
            self._push(tp["pitch_axis"], math.pi / 2.0)
            self._set_phase("t_transit2")
        elif self.t > 160:
            if not self.started_yaw:
                self._push(ZAX, tp["psi"])
                self.started_yaw = True
            self._push(tp["pitch_axis"], math.pi / 2.0)
            self._set_phase("t_transit2")

    def _ring_target(self, d, dz):
        arm = self.arm
        xy = arm["o"] + arm["a"] * d
        return np.array([xy[0], xy[1], arm["z0"] + arm["kz"] * d + dz])

    def _ph_t_transit2(self):
        tp = self.tp
        self.grip = 1.0
        self.gain = P["pos_gain"]
        d0 = P["arm_length"] + P["thread_start"]
        ring_t = self._ring_target(d0, 0.0)
        tgt = self._eef_for(tp["ring1"], tp["e1"], tp["R1"], ring_t, self.R_goal)
        tgt[2] = P["tool_carry_z"]
        self.p_target = tgt
        if (not self.segments and self._pos_err() < 0.012 and self._rot_err() < 0.06) or self.t > 130:
            self._set_phase("t_lower")

    def _ph_t_lower(self):
        tp = self.tp
        self.grip = 1.0
        self.gain = P["fine_gain"]
        d0 = P["arm_length"] + P["thread_start"]
        ring_t = self._ring_target(d0, P["hook_dz"])
        self.p_target = self._eef_for(tp["ring1"], tp["e1"], tp["R1"], ring_t, self.R_goal)
        if (self.t > 6 and self._pos_err() < 0.003) or self.t > 50:
            self.d_thread = d0
            self._set_phase("t_thread")

    def _ph_t_thread(self):
        tp = self.tp
        self.grip = 1.0
        self.gain = P["fine_gain"]
        dT = P["thread_depth"]
        if self.d_thread is None:
            self.d_thread = P["arm_length"] + P["thread_start"]
        self.d_thread = max(dT, self.d_thread - P["thread_rate"])
        ring_t = self._ring_target(self.d_thread, P["hook_dz"])
        self.p_target = self._eef_for(tp["ring1"], tp["e1"], tp["R1"], ring_t, self.R_goal)
        if (self.d_thread <= dT + 1e-9 and self._pos_err() < 0.004) or self.t > 60:
            self._set_phase("t_drop")

    def _ph_t_drop(self):
        tp = self.tp
        self.grip = 1.0
        self.gain = P["fine_gain"]
        ring_t = self._ring_target(P["thread_depth"], -P["hang_drop"])
        self.p_target = self._eef_for(tp["ring1"], tp["e1"], tp["R1"], ring_t, self.R_goal)
        if self.t >= 10:
            self.hold = None
            self._set_phase("t_release")

    def _ph_t_release(self):
        if self.t == 0 or self.hold is None:
            self.hold = self.eef.copy()
        self.grip = -1.0
        self.gain = P["fine_gain"]
        self.p_target = self.hold.copy()
        if self.t >= 12:
            self._set_phase("t_retreat")

    def _ph_t_retreat(self):
        self.grip = -1.0
        self.gain = P["pos_gain"]
        a = self.arm["a"]
        self.p_target = self.hold + np.array([a[0], a[1], 0.0]) * 0.10
        if self._pos_err() < 0.015 or self.t > 40:
            self.hold = self.p_target.copy()
            self._set_phase("t_away")

    def _ph_t_away(self):
        self.grip = -1.0
        self.gain = P["pos_gain"]
        self.p_target = self.hold + np.array([0.0, 0.0, 0.06])
        if self._pos_err() < 0.015 or self.t > 30:
            self.hold = self.p_target.copy()
            self._set_phase("idle")

    def _ph_idle(self):
        self.grip = -1.0
        self.gain = P["pos_gain"]
        if self.hold is not None:
            self.p_target = self.hold.copy()
