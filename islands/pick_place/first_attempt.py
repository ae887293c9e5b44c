"""First attempt for pick_place, written from the system prompt alone: there was no parent
program and no feedback from any episode.

Approach: the Vision back-projects the agentview depth and keeps the points inside the left bin,
above its floor. It builds an 8 mm max-height map of them, then peels objects off from the
highest down: tall (milk or cereal, told apart by colour and elongation), mid height (can) and
low (bread, or a fallen white milk carton). For each object it reports the centre, the top and
the axis to close across (from the minimum-area rectangle of the top face). The Controller picks
milk, cereal, can, then bread. For each object it goes above the object at travel height, turns
the fingers across the object's narrow side (the yaw with no neighbours in the fingers' way),
goes down, closes and checks the grip from gripper_qpos. It then lifts clear of the walls,
carries the object to a point in its own quadrant that lies towards the robot, lowers it to just
above the floor, releases and backs off upwards. It plans again only on a detection taken with
the arm out of the camera's way.
"""
import math

import numpy as np
import cv2

from evo_aor.vision import down_orientation, finger_axis, gripper_yaw, orientation_action, wrap_angle

STRATEGY = "height-map segmentation of the left bin, then top-down grasps of milk, cereal, can, bread in turn, each carried high and lowered into its quadrant"

PARAMS = {
    "gain": (18.0, 6.0, 35.0),            # translation action per metre of error
    "min_act": (0.10, 0.0, 0.3),          # smallest translation action while still > 3 mm away
    "rot_gain": (0.8, 0.3, 2.0),          # orientation_action gain
    "z_travel": (1.05, 1.0, 1.15),        # eef height for empty moves
    "carry_clear": (0.08, 0.04, 0.15),    # carried object's bottom above the bin wall tops
    "depth_tall": (0.055, 0.03, 0.08),    # fingertips below the top of milk / cereal
    "depth_can": (0.05, 0.025, 0.065),    # fingertips below the top of the can
    "depth_bread": (0.035, 0.02, 0.045),  # fingertips below the top of the bread
    "min_tip": (0.012, 0.006, 0.03),      # lowest fingertip height above the floor
    "xy_tol": (0.008, 0.004, 0.015),      # xy error allowed before the last part of the descent
    "close_steps": (13.0, 8.0, 25.0),
    "release_steps": (8.0, 4.0, 20.0),
    "release_gap": (0.015, 0.005, 0.04),  # object bottom above the floor at release
    "retreat_h": (0.10, 0.06, 0.20),
    "fail_q": (0.47, 0.43, 0.51),         # gripper_qpos[0] above this: closed on nothing
    "settle_steps": (6.0, 0.0, 14.0),
    "max_attempts": (2.0, 1.0, 4.0),
    "occ_z": (0.845, 0.835, 0.855),       # a cell higher than this is occupied
    "tall_z": (0.925, 0.91, 0.94),        # top above this: milk / cereal
    "mid_z": (0.884, 0.875, 0.893),       # top above this (and below tall_z): can
    "white_s": (60.0, 30.0, 100.0),       # saturation below this (and bright) counts as white
    "milk_px": (0.0, -0.04, 0.05),
    "milk_py": (0.155, 0.11, 0.21),
    "bread_px": (0.175, 0.16, 0.235),
    "bread_py": (0.15, 0.10, 0.21),
    "cereal_px": (0.0, -0.03, 0.04),
    "cereal_py": (0.395, 0.36, 0.44),
    "can_px": (0.165, 0.16, 0.235),
    "can_py": (0.35, 0.345, 0.46),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

NAMES = ("milk", "bread", "cereal", "can")
ORDER = ("milk", "cereal", "can", "bread")
NOMINAL_H = {"milk": 0.144, "bread": 0.048, "cereal": 0.15, "can": 0.08}
FLOOR = 0.82
WALL_TOP = 0.92
TIP_BELOW = 0.009
# height-map grid over the left bin's interior (1.5 cm inside its walls)
GX0, GX1 = -0.085, 0.285
GY0, GY1 = -0.485, -0.015
CELL = 0.008
NX = int(math.ceil((GX1 - GX0) / CELL))
NY = int(math.ceil((GY1 - GY0) / CELL))
K3 = np.ones((3, 3), np.uint8)


def _largest(mask):
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    if n == 2:
        return lab == 1
    counts = np.bincount(lab.ravel(), minlength=n)
    counts[0] = 0
    return lab == int(np.argmax(counts))


class Vision:
    def reset(self, camera):
        self._cam = camera
        self._p1 = None
        self._ray = None
        self._shape = None
        self.det_step = -1
        self.dets = {}
        self.last_pos = {}
        self.obst_xy = np.zeros((0, 2))
        self.obst_lab = np.zeros((0,), int)

    def _prepare(self, camera, h, w):
        self._shape = (h, w)
        self._p1 = None
        rows, cols = np.mgrid[0:h, 0:w]
        r = rows.ravel()
        c = cols.ravel()
        try:
            p1 = np.asarray(camera.backproject(r, c, np.ones(r.size)), dtype=float)
            p2 = np.asarray(camera.backproject(r, c, np.full(r.size, 2.0)), dtype=float)
            if p1.shape == (r.size, 3) and p2.shape == (r.size, 3):
                self._p1 = p1
                self._ray = p2 - p1
        except Exception:
            self._p1 = None

    def _measure(self, part, Hg, ps, hs, cid):
        hv = np.sort(Hg[part])
        if hv.size < 3:
            return None
        t = float(hv[hv.size - 3])
        pm = part.ravel()[cid]
        po = ps[pm]
        ho = hs[pm]
        if po.shape[0] < 5:
            return None
        face_tol = 0.02 if t > P["tall_z"] else 0.012
        fm = po[:, 2] > t - face_tol
        if int(fm.sum()) < 8:
            fm = np.ones(po.shape[0], bool)
        xy = po[fm, :2]
        rect = cv2.minAreaRect(np.ascontiguousarray(xy * 1000.0, dtype=np.float32))
        box = cv2.boxPoints(rect)
        e1 = box[1] - box[0]
        e2 = box[2] - box[1]
        l1 = float(np.hypot(e1[0], e1[1]))
        l2 = float(np.hypot(e2[0], e2[1]))
        sv = e1 if l1 <= l2 else e2
        ns = float(np.hypot(sv[0], sv[1]))
        if ns < 1e-6:
            su = np.array([1.0, 0.0])
        else:
            su = np.array([sv[0], sv[1]], float) / ns
        lu = np.array([-su[1], su[0]])
        m0 = xy.mean(axis=0)
        a = (xy - m0) @ su
        b = (xy - m0) @ lu
        a0, a1 = np.percentile(a, [2.0, 98.0])
        b0, b1 = np.percentile(b, [2.0, 98.0])
        centre = m0 + su * 0.5 * (a0 + a1) + lu * 0.5 * (b0 + b1)
        W = float(a1 - a0) + 0.004
        L = float(b1 - b0) + 0.004
        if W > L:
            W, L = L, W
            su, lu = lu, su
        fh = ho[fm]
        white = float(np.mean((fh[:, 1] < P["white_s"]) & (fh[:, 2] > 100)))
        return {"t": t, "cx": float(centre[0]), "cy": float(centre[1]), "L": L, "W": W,
                "phi": math.atan2(su[1], su[0]), "white": white,
                "count": int(part.sum()), "core": part, "label": -1, "lying": False}

    def _detect(self, obs):
        cam = self._cam if self._cam is not None else obs.camera
        depth = np.asarray(obs.depth, dtype=np.float64)
        if depth.ndim == 3:
            depth = depth[..., 0]
        h, w = depth.shape
        if self._shape != (h, w):
            self._prepare(cam, h, w)
        rgb = np.ascontiguousarray(np.asarray(obs.rgb)[..., :3], dtype=np.uint8)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.float64)
        z = depth.ravel()
        valid = np.isfinite(z) & (z > 0.05) & (z < 3.0)
        vi = np.nonzero(valid)[0]
        if self._p1 is not None:
            pts = self._p1[vi] + self._ray[vi] * (z[vi] - 1.0)[:, None]
        else:
            pts = np.asarray(cam.backproject(vi // w, vi % w, z[vi]), dtype=float)
            if pts.shape != (vi.size, 3):
                return False
        x = pts[:, 0]
        y = pts[:, 1]
        zz = pts[:, 2]
        sel = (x > GX0) & (x < GX1) & (y > GY0) & (y < GY1) & (zz > FLOOR + 0.018) & (zz < 1.03)
        ps = pts[sel]
        hs = hsv[vi[sel]]
        Hf = np.zeros(NX * NY)
        Sf = np.zeros(NX * NY)
        Vf = np.zeros(NX * NY)
        ix = np.clip(((ps[:, 0] - GX0) / CELL).astype(int), 0, NX - 1)
        iy = np.clip(((ps[:, 1] - GY0) / CELL).astype(int), 0, NY - 1)
        cid = ix * NY + iy
        if ps.shape[0] > 0:
            order = np.lexsort((ps[:, 2], cid))
            cs = cid[order]
            last = np.ones(cs.size, bool)
            last[:-1] = cs[1:] != cs[:-1]
            j = order[last]
            Hf[cid[j]] = ps[j, 2]
            Sf[cid[j]] = hs[j, 1]
            Vf[cid[j]] = hs[j, 2]
        Hg = Hf.reshape(NX, NY)
        Sg = Sf.reshape(NX, NY)
        Vg = Vf.reshape(NX, NY)

        # peel objects off, highest first
        remaining = Hg > P["occ_z"]
        objs = []
        for _ in range(10):
            if int(remaining.sum()) < 4:
                break
            n, lab = cv2.connectedComponents(remaining.astype(np.uint8), connectivity=8)
            counts = np.bincount(lab.ravel(), minlength=n)
            best_t = -1.0
            best_m = None
            for kk in range(1, n):
                m = lab == kk
                if counts[kk] < 4:
                    remaining[m] = False
                    continue
                hv = np.sort(Hg[m])
                t = float(hv[max(0, hv.size - 3)])
                if t > best_t:
                    best_t = t
                    best_m = m
            if best_m is None:
                break
            tall = best_t > P["tall_z"]
            tol = 0.045 if tall else 0.02
            core = _largest(best_m & (Hg > best_t - tol))
            if not core.any():
                remaining[best_m] = False
                continue
            ring = cv2.dilate(core.astype(np.uint8), K3).astype(bool) & best_m & ~core
            remaining &= ~(core | ring)
            parts = [core]
            if tall:
                wc = core & (Sg < P["white_s"]) & (Vg > 100)
                nc = core & ~wc
                if int(wc.sum()) >= 12 and int(nc.sum()) >= 12:
                    parts = [_largest(wc), _largest(nc)]
            for part in parts:
                if int(part.sum()) >= 4:
                    o = self._measure(part, Hg, ps, hs, cid)
                    if o is not None:
                        objs.append(o)

        # classify
        dets = {}
        tall_o = [o for o in objs if o["t"] > P["tall_z"] and o["count"] >= 8]
        mid_o = [o for o in objs if P["mid_z"] < o["t"] <= P["tall_z"] and o["count"] >= 8]
        low_o = [o for o in objs if o["t"] <= P["mid_z"] and o["count"] >= 6]

        def cereal_score(o):
            return 2.0 * (o["L"] / max(o["W"], 1e-3) - 1.5) + 3.0 * (0.45 - o["white"])

        tall_o.sort(key=lambda o: -o["count"])
        if len(tall_o) >= 2:
            a, b = tall_o[0], tall_o[1]
            if cereal_score(a) >= cereal_score(b):
                dets["cereal"], dets["milk"] = a, b
            else:
                dets["cereal"], dets["milk"] = b, a
        elif len(tall_o) == 1:
            o = tall_o[0]
            dets["cereal" if cereal_score(o) > 0 else "milk"] = o
        if mid_o:
            dets["can"] = max(mid_o, key=lambda o: o["count"])
        if "milk" not in dets:
            lying = [o for o in low_o if o["white"] > 0.5 and o["L"] > 0.08 and o["count"] >= 15]
            if lying:
                o = max(lying, key=lambda o: o["count"])
                o["lying"] = True
                dets["milk"] = o
        breads = [o for o in low_o if not o["lying"] and o["white"] < 0.5]
        if breads:
            dets["bread"] = max(breads, key=lambda o: o["count"])
        for name, o in dets.items():
            o["label"] = NAMES.index(name)

        xs, labs = [], []
        for o in objs:
            cells = np.argwhere(o["core"])
            if cells.shape[0] == 0:
                continue
            cxy = np.stack([GX0 + (cells[:, 0] + 0.5) * CELL, GY0 + (cells[:, 1] + 0.5) * CELL], axis=1)
            xs.append(cxy)
            labs.append(np.full(cells.shape[0], o["label"], int))
        self.obst_xy = np.concatenate(xs, axis=0) if xs else np.zeros((0, 2))
        self.obst_lab = np.concatenate(labs, axis=0) if labs else np.zeros((0,), int)
        self.dets = dets
        return True

    def __call__(self, obs) -> dict:
        step = int(obs.step)
        eef = np.asarray(obs.eef_pos, dtype=float)
        clear = bool(eef[1] > 0.06 or eef[0] < -0.17)
        if step % 2 == 0 and (step <= 16 or clear):
            try:
                if self._detect(obs):
                    self.det_step = step
            except Exception:
                pass
        feats = {
            "eef_pos": eef,
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": step,
            "clear": clear,
            "det_step": self.det_step,
            "obst_xy": self.obst_xy,
            "obst_lab": self.obst_lab,
        }
        for n in NAMES:
            o = self.dets.get(n)
            if o is not None:
                hh = 0.0245 if o["lying"] else 0.5 * NOMINAL_H[n]
                pos = np.array([o["cx"], o["cy"], o["t"] - hh])
                self.last_pos[n] = pos
                feats[f"{n}_pos"] = pos
                feats[f"{n}_detected"] = True
                feats[f"{n}_top"] = o["t"]
                feats[f"{n}_phi"] = o["phi"]
                feats[f"{n}_L"] = o["L"]
                feats[f"{n}_W"] = o["W"]
                feats[f"{n}_lying"] = o["lying"]
            else:
                feats[f"{n}_pos"] = self.last_pos.get(n, np.zeros(3))
                feats[f"{n}_detected"] = False
        return feats


def _pos_action(cur, goal):
    err = np.asarray(goal, dtype=float) - np.asarray(cur, dtype=float)
    a = np.clip(P["gain"] * err, -1.0, 1.0)
    n = float(np.linalg.norm(a))
    if 1e-9 < n < P["min_act"] and float(np.linalg.norm(err)) > 0.003:
        a = a * (P["min_act"] / n)
    return np.clip(a, -1.0, 1.0)


class Controller:
    phase = "init"

    def reset(self):
        self.phase = "init"
        self._step = 0
        self._start = 0
        self._anchor = None
        self._zh = []
        self._att = {n: 0 for n in NAMES}
        self._placed = {n: False for n in NAMES}
        self._plan_since = -1
        self._lower_det = -1
        self._kind = None
        self._psi = None
        self._theta0 = None
        self._tgt_det = -1
        self._cx = 0.0
        self._cy = 0.0
        self._top = FLOOR
        self._zg = 1.0
        self._zt = P["z_travel"]
        self._off = 0.1
        self._zc = 1.1
        self._zp = 0.95
        self._px = 0.0
        self._py = 0.0
        self._gx = 0.0
        self._gy = 0.0

    def _go(self, phase, eef):
        self.phase = phase
        self._start = self._step
        self._anchor = eef.copy()
        self._zh = []

    def _safe(self, eef, goal, zs):
        goal = np.asarray(goal, dtype=float).copy()
        dxy = math.hypot(goal[0] - eef[0], goal[1] - eef[1])
        if dxy > 0.03:
            if eef[2] < zs - 0.03:
                return np.array([eef[0], eef[1], max(zs, goal[2])])
            goal[2] = max(goal[2], zs)
        return goal

    def _choose(self, f):
        for k in ORDER:
            if f.get(f"{k}_detected", False) and self._att[k] < P["max_attempts"]:
                return k
        return None

    def _yaw_for(self, d, g):
        return g + ((d - self._theta0 - g + math.pi / 2) % math.pi) - math.pi / 2

    def _obst(self, f, d):
        xy = f.get("obst_xy")
        lab = f.get("obst_lab")
        if xy is None or lab is None or len(xy) == 0:
            return 0.0
        xy = np.asarray(xy, dtype=float)
        lab = np.asarray(lab)
        m = lab != NAMES.index(self._kind)
        rel = xy[m] - np.array([self._cx, self._cy])
        c, s = math.cos(d), math.sin(d)
        a = rel[:, 0] * c + rel[:, 1] * s
        b = -rel[:, 0] * s + rel[:, 1] * c
        return float(np.sum((np.abs(a) > 0.035) & (np.abs(a) < 0.075) & (np.abs(b) < 0.02)))

    def _choose_yaw(self, f, k, g):
        phi = float(f.get(f"{k}_phi", 0.0))
        L = float(f.get(f"{k}_L", 0.05))
        W = float(f.get(f"{k}_W", 0.05))
        cur = g + self._theta0
        if k == "can":
            dirs = [cur + dd for dd in (0.0, math.pi / 6, -math.pi / 6, math.pi / 3, -math.pi / 3, math.pi / 2)]
        elif L < 1.3 * max(W, 1e-3):
            dirs = [phi, phi + math.pi / 2]
        else:
            dirs = [phi]
        best, best_cost = g, 1e9
        for d in dirs:
            psi = self._yaw_for(d, g)
            cost = self._obst(f, d) + 0.3 * abs(psi - g)
            if cost < best_cost:
                best_cost = cost
                best = psi
        return best

    def _set_offset(self, zgrasp):
        self._off = zgrasp - FLOOR
        self._zc = max(WALL_TOP + P["carry_clear"] + self._off, P["z_travel"])
        self._zp = FLOOR + self._off + P["release_gap"]

    def _setup(self, f, k, g):
        self._kind = k
        pos = f[f"{k}_pos"]
        self._cx = float(pos[0])
        self._cy = float(pos[1])
        self._top = float(f.get(f"{k}_top", pos[2]))
        lying = bool(f.get(f"{k}_lying", False))
        if k in ("milk", "cereal") and not lying:
            depth = P["depth_tall"]
        elif k == "can":
            depth = P["depth_can"]
        else:
            depth = P["depth_bread"]
        tips = max(self._top - depth, FLOOR + P["min_tip"])
        self._zg = tips + TIP_BELOW
        self._zt = max(P["z_travel"], self._top + 0.07)
        self._set_offset(self._zg)
        self._px = P[f"{k}_px"]
        self._py = P[f"{k}_py"]
        self._psi = self._choose_yaw(f, k, g)
        self._tgt_det = int(f.get("det_step", -1))

    def get_action(self, features) -> list:
        f = features
        eef = np.asarray(f["eef_pos"], dtype=float)
        quat = np.asarray(f["eef_quat"], dtype=float)
        q0 = float(np.asarray(f["gripper_qpos"], dtype=float)[0])
        self._step = int(f.get("step", self._step + 1))
        det = int(f.get("det_step", -1))
        if self._anchor is None:
            self._anchor = eef.copy()
            self._start = self._step
        if self._theta0 is None:
            fa = np.asarray(finger_axis(0.0), dtype=float)
            self._theta0 = math.atan2(fa[1], fa[0])
        g = float(gripper_yaw(quat))
        if self._psi is None:
            self._psi = g
        el = self._step - self._start
        grip = -1.0
        goal = self._anchor.copy()
        ph = self.phase
        k = self._kind

        if ph == "init":
            if det >= P["settle_steps"] or el > 40:
                self._plan_since = -1
                self._go("plan", eef)

        elif ph == "plan":
            if det > self._plan_since:
                k = self._choose(f)
                if k is not None:
                    self._setup(f, k, g)
                    self._go("to_pick", eef)
                else:
                    self._plan_since = det
                    self._go("idle", eef)
            else:
                if not f.get("clear", False):
                    view = np.array([min(max(eef[0], -0.05), 0.20), 0.12, P["z_travel"]])
                    goal = self._safe(eef, view, P["z_travel"])
                if el > 100:
                    self._plan_since = -1

        elif ph == "to_pick":
            if det > self._tgt_det and f.get("clear", False) and f.get(f"{k}_detected", False):
                npos = f[f"{k}_pos"]
                if math.hypot(npos[0] - self._cx, npos[1] - self._cy) < 0.05:
                    self._cx = float(npos[0])
                    self._cy = float(npos[1])
                self._tgt_det = det
            goal = self._safe(eef, [self._cx, self._cy, self._zt], self._zt)
            dxy = math.hypot(self._cx - eef[0], self._cy - eef[1])
            if dxy < 0.015 or el > 160:
                self._go("descend", eef)

        elif ph == "descend":
            dxy = math.hypot(self._cx - eef[0], self._cy - eef[1])
            yerr = abs(wrap_angle(g - self._psi))
            zgoal = self._zg
            if dxy > P["xy_tol"] or yerr > 0.12:
                zgoal = max(self._zg, self._top + 0.045)
            goal = np.array([self._cx, self._cy, zgoal])
            self._zh.append(float(eef[2]))
            stalled = (len(self._zh) > 6 and (self._zh[-7] - eef[2]) < 0.0015
                       and zgoal == self._zg and eef[2] < self._top + 0.03)
            if eef[2] < self._zg + 0.006 or stalled or el > 100:
                self._go("close", eef)

        elif ph == "close":
            grip = 1.0
            if el >= int(P["close_steps"]):
                if q0 > P["fail_q"]:
                    self._att[k] += 1
                    self._go("abort", eef)
                else:
                    self._gx = float(self._anchor[0])
                    self._gy = float(self._anchor[1])
                    self._set_offset(float(self._anchor[2]))
                    self._go("lift", eef)

        elif ph == "lift":
            grip = 1.0
            goal = np.array([self._gx, self._gy, self._zc])
            if el > 4 and q0 > P["fail_q"] + 0.02:
                self._att[k] += 1
                self._go("abort", eef)
            elif eef[2] > self._zc - 0.02 or el > 70:
                self._go("transit", eef)

        elif ph == "transit":
            grip = 1.0
            goal = np.array([self._px, self._py, self._zc])
            dxy = math.hypot(self._px - eef[0], self._py - eef[1])
            if q0 > P["fail_q"] + 0.03:
                self._att[k] += 1
                self._go("abort", eef)
            elif dxy < 0.03 or el > 170:
                self._lower_det = det
                self._go("lower", eef)

        elif ph == "lower":
            grip = 1.0
            dxy = math.hypot(self._px - eef[0], self._py - eef[1])
            zgoal = self._zp if dxy < 0.02 else max(self._zp, min(self._zc, eef[2]))
            goal = np.array([self._px, self._py, zgoal])
            self._zh.append(float(eef[2]))
            stalled = (len(self._zh) > 5 and (self._zh[-6] - eef[2]) < 0.0015
                       and zgoal == self._zp and eef[2] < self._zp + 0.06)
            if eef[2] < self._zp + 0.006 or stalled or el > 80:
                self._go("release", eef)

        elif ph == "release":
            grip = -1.0
            if el >= int(P["release_steps"]):
                self._go("retreat", eef)

        elif ph == "retreat":
            grip = -1.0
            goal = np.array([self._px, self._py, self._zp + P["retreat_h"]])
            if eef[2] > goal[2] - 0.015 or el > 45:
                self._placed[k] = True
                self._plan_since = self._lower_det
                self._go("plan", eef)

        elif ph == "abort":
            grip = -1.0
            goal = np.array([self._anchor[0], self._anchor[1], self._zt])
            if (el > 6 and eef[2] > self._zt - 0.03) or el > 50:
                self._plan_since = det
                self._go("plan", eef)

        elif ph == "idle":
            grip = -1.0
            if det > self._plan_since:
                if self._choose(f) is not None:
                    self._plan_since = det - 1
                    self._go("plan", eef)
                else:
                    self._plan_since = det

        dpos = _pos_action(eef, goal)
        drot = np.asarray(orientation_action(quat, down_orientation(self._psi), P["rot_gain"]), dtype=float)
        return [float(dpos[0]), float(dpos[1]), float(dpos[2]),
                float(drot[0]), float(drot[1]), float(drot[2]), float(grip)]
