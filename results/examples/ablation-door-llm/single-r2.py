"""First attempt, written from the system prompt alone (no parent program, no episode feedback).

Approach:
- Vision: in the first agentview frames (steps 0-2) segment the brass lever by HSV colour,
  back-project it with depth inside a world box around the door handle, and read off the lever's
  free end (handle_pos), its direction in x-y (the door's yaw) and the hub (from the visible hub
  stem, blended with a nominal lever length). The estimate is then locked (no more renders).
- Controller: open the gripper, point the hand horizontally at the door (along -door normal) with
  the fingers closing vertically, stop in front of the lever, push in along the door normal so the
  fingers straddle the lever's top and bottom faces and close a few cm in from its free end;
  swing the grasp point down along an arc about the hub axis while tilting the hand with the
  lever, until the handle is turned past the latch (~80 degrees); then pull the grasp point along
  an arc about the door's estimated hinge (opening towards +y) to ~0.4 rad, hold, and end.
  Missed grasps (gripper closes on nothing) are retried a couple of times.
"""
import math

import numpy as np
import cv2

from evo_aor.vision import (
    blob_points,
    down_orientation,
    finger_axis,
    gripper_yaw,
    hsv_mask,
    orientation_action,
    position_action,
    quat_to_matrix,
    rotation_vector,
    wrap_angle,
)

STRATEGY = ("side grasp: point the hand at the door and push in so the fingers pinch the lever's top "
            "and bottom, roll it down about the hub past the latch, then pull the grasp along an arc "
            "about the hinge")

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
    # prior on the handle's place (the task's 200-reset window; its height is fixed at 1.075 m)
    "z_tol": (0.003, 0.0, 0.02),
    "x_margin": (0.03, 0.01, 0.06),
    "y_margin": (0.012, 0.004, 0.04),
    # grasp
    "grasp_inset": (0.03, 0.01, 0.06),
    "grasp_dy": (0.0, -0.015, 0.015),
    "grasp_depth": (0.016, 0.0, 0.035),
    "pre_back": (0.09, 0.05, 0.15),
    "insert_gate": (0.015, 0.008, 0.03),
    "approach_gain": (15.0, 5.0, 25.0),
    "descend_gain": (15.0, 5.0, 25.0),
    "descend_limit": (0.6, 0.2, 1.0),
    "track_gain": (20.0, 8.0, 30.0),
    "rot_gain": (0.8, 0.3, 1.5),
    "preclose_steps": (0.0, 0.0, 4.0),
    "close_steps": (14.0, 8.0, 25.0),
    "miss_q": (0.48, 0.42, 0.51),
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
    "open_done": (0.34, 0.31, 0.40),
    "hold_steps": (10.0, 5.0, 40.0),
    # integral correction of the steady-state tracking offset (free-space phases)
    "i_gain": (0.8, 0.0, 2.0),
    "i_max": (0.6, 0.2, 1.0),
    "i_zone": (0.06, 0.03, 0.10),
    "i_rot_gain": (0.15, 0.0, 0.4),
    "i_rot_max": (0.3, 0.1, 0.6),
    "i_decay": (0.95, 0.8, 1.0),
    "gate_growth": (0.0005, 0.0, 0.002),
    "approach_timeout": (60.0, 40.0, 90.0),
    # last-resort 4th attempt: plain proportional line-up with the integrators unwound
    "last_miss_q": (0.50, 0.48, 0.515),
    "last_try_step": (340.0, 280.0, 400.0),
    "plain_extra_depth": (0.0, 0.0, 0.015),
    # last-resort 4th attempt: grasp closer to the lever's free end (away from the hub side)
    "last_inset": (0.015, 0.008, 0.03),
}
P = {name: spec[0] for name, spec in PARAMS.items()}

NOMINAL_END = np.array([-0.14, -0.25, 1.075])
HANDLE_X = (-0.16, -0.12)
HANDLE_Y = (-0.26, -0.24)
HANDLE_Z = 1.075


def _clamp_to_prior(end):
    # the handle's height never changes between resets and its x-y stay in a known window:
    # keep the vision estimate inside them so a contaminated estimate cannot misplace the grasp
    e = np.array(end, dtype=float).reshape(3)
    if not np.all(np.isfinite(e)):
        return NOMINAL_END.copy()
    e[0] = float(np.clip(e[0], HANDLE_X[0] - P["x_margin"], HANDLE_X[1] + P["x_margin"]))
    e[1] = float(np.clip(e[1], HANDLE_Y[0] - P["y_margin"], HANDLE_Y[1] + P["y_margin"]))
    e[2] = HANDLE_Z + float(np.clip(e[2] - HANDLE_Z, -P["z_tol"], P["z_tol"]))
    return e
MAX_RETRIES = 2
ZHAT = np.array([0.0, 0.0, 1.0])


def _rot_axis(axis, angle):
    a = np.asarray(axis, dtype=float).reshape(3)
    nrm = float(np.linalg.norm(a))
    if nrm < 1e-9:
        return np.eye(3)
    a = a / nrm
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class Vision:
    def reset(self, camera):
        self._camera = camera
        self._samples = []
        self._locked = None

    def _detect(self, obs):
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
        pts = blob_points(cam, mask, depth,
                          low=np.array([-0.34, -0.36, 1.00]),
                          high=np.array([0.08, -0.16, 1.15]),
                          min_points=15)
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
        z_lever = float(np.clip(zt - P["lever_half_h"], 1.055, 1.095))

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
        return (_clamp_to_prior(np.median(ends, axis=0)), psi, L, True)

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
        end, psi, L, det = current
        return {
            "handle_pos": np.array(end, dtype=float),
            "handle_detected": bool(det),
            "handle_yaw": float(psi),
            "lever_len": float(L),
            "eef_pos": np.asarray(obs.eef_pos, dtype=float),
            "eef_quat": np.asarray(obs.eef_quat, dtype=float),
            "gripper_qpos": np.asarray(obs.gripper_qpos, dtype=float),
            "step": step,
        }


class Controller:
    phase = "approach"

    def reset(self):
        self.phase = "approach"
        self._t = 0
        self._yaw_flip = None
        self._retries = 0
        self._extra_depth = 0.0
        self._grip_hold = -1.0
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
        self._ipos = np.zeros(3)
        self._irot = np.zeros(3)
        self._plain = False
        self._step = 0

    def _go(self, name):
        self.phase = name
        self._t = 0

    # ---------------------------------------------------------------- geometry
    def _geometry(self, f, quat):
        end = np.asarray(f["handle_pos"], dtype=float).reshape(3)
        if not np.all(np.isfinite(end)):
            end = NOMINAL_END.copy()
        psi = float(f.get("handle_yaw", 0.0))
        L = float(f.get("lever_len", P["lever_len"]))
        c, s = math.cos(psi), math.sin(psi)
        self._u = np.array([c, s, 0.0])           # from free end towards hub
        self._n = np.array([-s, c, 0.0])          # hub axis / door normal (+y)
        self._hub = end + L * self._u
        inset = P["last_inset"] if self._plain else P["grasp_inset"]
        self._r = max(L - inset, 0.06)
        fa0 = np.asarray(finger_axis(0.0), dtype=float).reshape(-1)
        a0 = math.atan2(float(fa0[1]), float(fa0[0]))
        yaw_c = wrap_angle(math.atan2(self._n[1], self._n[0]) - a0)
        if self._yaw_flip is None:
            cur = gripper_yaw(quat)
            d0 = abs(wrap_angle(yaw_c - cur))
            d1 = abs(wrap_angle(yaw_c + math.pi - cur))
            self._yaw_flip = 0 if d0 <= d1 else 1
        yaw = wrap_angle(yaw_c + math.pi * self._yaw_flip)
        Rd = np.asarray(down_orientation(yaw), dtype=float)
        # the hand's local approach axis (pointing out between the fingers)
        self._a_local = Rd.T @ np.array([0.0, 0.0, -1.0])
        # side grasp: tip the downward hand by -90 deg about the lever axis u, so it points along -n
        # (towards the door) and its fingers (closing along n when pointing down) close vertically
        self._R0 = _rot_axis(self._u, -0.5 * math.pi) @ Rd
        hx, hy = P["hinge_dx"], P["hinge_dy"]
        self._H = np.array([end[0] - (c * hx - s * hy), end[1] - (s * hx + c * hy), end[2]])

    def _depth(self):
        return P["grasp_depth"] + self._extra_depth

    def _lever_point(self, phi):
        return (self._hub - self._r * math.cos(phi) * self._u
                - self._r * math.sin(phi) * ZHAT + P["grasp_dy"] * self._n)

    def _R_turn(self, phi):
        return _rot_axis(self._n, -phi * P["turn_follow"]) @ self._R0

    def _eef_target(self, phi):
        R = self._R_turn(phi)
        return self._lever_point(phi) + self._depth() * (R @ self._a_local), R

    def _phi_act(self, eef, quat):
        Rc = quat_to_matrix(quat)
        g = eef - self._depth() * (Rc @ self._a_local) - P["grasp_dy"] * self._n
        rel = g - self._hub
        along = -float(rel @ self._u)
        down = -float(rel[2])
        return math.atan2(down, along)

    def _theta(self, eef):
        d = eef[:2] - self._H[:2]
        return wrap_angle(math.atan2(d[1], d[0]) - self._pull_ang0)

    def _act(self, eef, quat, target, R, gain, grip, limit=1.0, integ=None):
        pos = np.asarray(position_action(eef, target, gain, limit), dtype=float).reshape(3)
        rot = np.asarray(orientation_action(quat, R, P["rot_gain"], 1.0), dtype=float).reshape(3)
        if integ == "acc" and not self._plain:
            # integrate only the line-up (cross) error, never the depth along the door normal
            e = np.asarray(target, dtype=float).reshape(3) - eef
            e = e - float(e @ self._n) * self._n
            if float(np.linalg.norm(e)) < P["i_zone"]:
                self._ipos = np.clip(self._ipos + P["i_gain"] * e, -P["i_max"], P["i_max"])
            rv = np.asarray(rotation_vector(R @ quat_to_matrix(quat).T), dtype=float).reshape(3)
            if np.all(np.isfinite(rv)) and float(np.linalg.norm(rv)) < 0.4:
                self._irot = np.clip(self._irot + P["i_rot_gain"] * rv,
                                     -P["i_rot_max"], P["i_rot_max"])
        elif integ == "decay":
            self._ipos = self._ipos * P["i_decay"]
            self._irot = self._irot * P["i_decay"]
        if integ is not None:
            pos = np.clip(pos + self._ipos, -limit, limit)
            rot = np.clip(rot + self._irot, -1.0, 1.0)
        return [float(v) for v in pos] + [float(v) for v in rot] + [float(grip)]

    def _retry(self):
        self._retries += 1
        self._extra_depth = min(self._extra_depth + 0.005, 0.015)
        if self._retries > MAX_RETRIES:
            # last resort after three integral-assisted misses: unwind the integrators and line up
            # with the plain proportional law (what solved these seeds before the integral existed)
            self._plain = True
            self._ipos = np.zeros(3)
            self._irot = np.zeros(3)
            self._extra_depth = P["plain_extra_depth"]
        self._phi_cmd = 0.0
        self._phi_ok = 0
        self._grip_hold = -1.0
        self._go("approach")

    # ---------------------------------------------------------------- phases
    def get_action(self, features):
        f = features
        eef = np.asarray(f["eef_pos"], dtype=float).reshape(3)
        quat = np.asarray(f["eef_quat"], dtype=float).reshape(4)
        q0 = float(np.asarray(f["gripper_qpos"], dtype=float).reshape(-1)[0])
        try:
            self._step = int(f.get("step", self._step + 1))
        except Exception:
            self._step += 1
        self._geometry(f, quat)
        self._t += 1
        ph = self.phase
        if ph == "approach":
            return self._approach(eef, quat)
        if ph == "descend":
            return self._descend(eef, quat)
        if ph == "close":
            return self._close(eef, quat, q0)
        if ph == "turn":
            return self._turn(eef, quat, q0)
        if ph == "pull":
            return self._pull(eef, quat, q0)
        if ph == "hold":
            return self._hold(eef, quat)
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(self._grip_hold)]

    def _approach(self, eef, quat):
        grasp, R = self._eef_target(0.0)
        # stand off in front of the lever (along +n, towards the robot), hand pointing at the door
        pre = grasp + P["pre_back"] * self._n
        target = pre.copy()
        pc = int(round(P["preclose_steps"]))
        if self._t <= 10 or pc <= 0:
            grip = -1.0
            self._grip_hold = -1.0
        elif self._t <= 10 + pc:
            grip = 1.0
        else:
            grip = 0.0
            self._grip_hold = 0.0
        act = self._act(eef, quat, target, R, P["approach_gain"], grip, integ="acc")
        relp = eef - pre
        dep = float(relp @ self._n)
        cr = float(np.linalg.norm(relp - dep * self._n))
        rerr = float(np.linalg.norm(rotation_vector(R @ quat_to_matrix(quat).T)))
        if ((self._t > 10 + max(pc, 0) and cr < 0.015 and abs(dep) < 0.03 and rerr < 0.2)
                or self._t > P["approach_timeout"]):
            self._go("descend")
        return act

    def _descend(self, eef, quat):
        grasp, R = self._eef_target(0.0)
        n = self._n
        rel = eef - grasp
        back = float(rel @ n)
        cross = rel - back * n
        target = grasp.copy()
        gate = min(P["insert_gate"] + P["gate_growth"] * self._t, 0.03)
        if float(np.linalg.norm(cross)) > gate:
            # line up in x-z in front of the lever before pushing in along -n
            target = grasp + max(back, 0.0) * n
        act = self._act(eef, quat, target, R, P["descend_gain"], self._grip_hold,
                        limit=P["descend_limit"], integ="acc")
        err = float(np.linalg.norm(eef - grasp))
        if err < 0.006 or (self._t > 20 and err < 0.02) or self._t > 70:
            self._go("close")
        return act

    def _close(self, eef, quat, q0):
        grasp, R = self._eef_target(0.0)
        act = self._act(eef, quat, grasp, R, P["track_gain"], 1.0, integ="hold")
        if self._t >= int(round(P["close_steps"])):
            last = (self._retries == MAX_RETRIES and q0 > P["last_miss_q"]
                    and self._step < P["last_try_step"])
            if (q0 > P["miss_q"] and self._retries < MAX_RETRIES) or last:
                self._retry()
            else:
                self._lost_q = max(P["miss_q"], q0 + 0.04)
                self._phi_cmd = 0.0
                self._phi_ok = 0
                self._go("turn")
        return act

    def _turn(self, eef, quat, q0):
        phi_act = self._phi_act(eef, quat)
        goal = self._phi_goal
        self._phi_cmd = min(self._phi_cmd + P["turn_rate"], goal,
                            max(phi_act, 0.0) + P["turn_lead"])
        target, R = self._eef_target(self._phi_cmd)
        act = self._act(eef, quat, target, R, P["track_gain"], 1.0, integ="decay")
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
        self._theta_cmd = min(self._theta_cmd + P["open_rate"], P["open_goal"],
                              max(theta, 0.0) + P["open_lead"])
        act = self._hold_action(eef, quat)
        if theta > self._best_theta + 0.005:
            self._best_theta = theta
            self._best_t = self._t
        if theta >= P["open_goal"] - 0.02:
            self._go("hold")
        elif q0 > self._lost_q + 0.02 and self._t > 3:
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
        R = Rz @ self._pull_R
        return self._act(eef, quat, target, R, P["track_gain"], 1.0)

    def _hold(self, eef, quat):
        if self._pull_start is None:
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        act = self._hold_action(eef, quat)
        theta = self._theta(eef)
        if self._t >= int(round(P["hold_steps"])):
            if theta >= P["open_done"]:
                self.phase = "done"
            elif self._pulls < 3:
                self._go("pull")
        return act
