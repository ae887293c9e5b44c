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
    down_orientation,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    orientation_action,
    param_values,
    red_mask,
    wrap_angle,
)

STRATEGY = "fixed-yaw centred top-down place whose descend starts once the hover is within 1 cm in x-y and anywhere from 1 cm below to 2 cm above the hover height (the descend keeps centring in x-y on the way down and closes on arrival with no hold), fingers closing 3 cm above the grasp height, a lift that also heads in x-y towards a safe ring around cubeB and hands over at cubeA-clears-cubeB, a 0.92 m carry, descend and place keeping a minimum downward speed, a settled-grip lift, release at the rest height over cubeB (stall release only when low), turning the fingers 90 degrees when cubeB sits where a finger would come down, and retrying after a missed grasp"

PARAMS = {
    "hover_height": (0.08, 0.05, 0.15),  # m above cubeA's centre before descending
    "gain": (10.0, 4.0, 20.0),  # action per metre of position error
    "smoothing": (0.5, 0.2, 1.0),  # EMA weight of the new action
    "xy_tolerance": (0.01, 0.002, 0.02),  # m, x-y alignment before descending (the descend keeps centring in x-y on the way down)
    "hover_z_slack": (0.02, 0.0, 0.05),  # m above the hover height from which the descend may already start (one-sided; never more than 1 cm below it); 0 = the old +-1 cm gate
    "grasp_z_offset": (0.0, -0.01, 0.015),  # m, eef height relative to cubeA's centre at grasp
    "descend_overshoot": (0.01, 0.0, 0.02),  # m, the descend aims this far below the grasp height (no slow tail); 0 = aim at it
    "grasp_steps": (15, 5, 30),  # most steps holding still while the fingers close
    "grasp_min_steps": (10, 6, 20),  # fewest steps of the close before settled fingers may lift
    "settle_rate": (0.003, 0.001, 0.01),  # rad/step: the finger joint counts as settled below this
    "miss_qpos": (0.47, 0.42, 0.51),  # finger joint above this in lift/carry: nothing in the hand
    "carry_start_z": (0.89, 0.88, 1.0),  # m, eef height from which the carry to cubeB may start (0.89: cubeA's bottom ~2 cm above cubeB's top)
    "carry_height": (0.92, 0.9, 1.05),  # m, height the carry heads for over cubeB (0.92: cubeA's bottom ~5 cm above cubeB's top; lower = shorter place descent)
    "lift_aim_height": (0.98, 0.9, 1.1),  # m, the lift heads for max(this, carry_height) so it climbs at full speed up to the carry handover
    "place_clearance": (0.004, 0.0, 0.02),  # m, cubeA's bottom above cubeB's top at release
    "release_steps": (10, 4, 30),
    "retract_height": (0.1, 0.05, 0.2),
    "stall_steps": (10, 6, 30),  # place steps without 1 mm of descent: cubeA rests on cubeB, release
    "view_offset": (0.12, 0.1, 0.2),  # m, -x offset from cubeA of the re-look pose after a miss
    "view_height": (1.0, 0.95, 1.1),  # m, height of the re-look pose
    "recover_steps": (30, 15, 60),  # steps going to / at the re-look pose (gripper opens, vision looks)
    "finger_clearance": (0.04, 0.0, 0.06),  # m, Chebyshev gap cubeB centre - finger landing spot below which the fingers turn 90 deg (0 disables)
    "yaw_gain": (0.8, 0.3, 1.2),  # orientation_action gain while holding a turned grasp yaw
    "yaw_tolerance": (0.06, 0.02, 0.15),  # rad, yaw alignment before descending with turned fingers
    "blocked_height": (0.01, 0.005, 0.03),  # m above grasp height: a stalled descent higher than this is blocked
    "place_start_xy": (0.02, 0.006, 0.04),  # m, x-y error to cubeB at which the carry hands over to the straight-line place
    "place_overshoot": (0.01, 0.0, 0.02),  # m, the place aims this far below cubeA's rest height (no slow tail); 0 = aim at it
    "place_xy_tolerance": (0.01, 0.004, 0.02),  # m, x-y error to cubeB's centre allowed at the release height
    "stall_release_height": (0.02, 0.01, 0.05),  # m above the rest height below which a stalled place releases at once
    "descend_min_speed": (0.5, 0.0, 0.9),  # least downward action in the descend (no slow proportional tail); 0 = parent behaviour
    "place_min_speed": (0.35, 0.0, 0.8),  # least downward action in the place (no slow proportional tail); 0 = parent behaviour
    "preclose_height": (0.03, 0.0, 0.04),  # m above the grasp height from which the fingers start closing on the way down (0.03: ~5 close steps before arrival, pads still ~7 cm apart > cubeA's 5.7 cm diagonal); 0 disables
    "lift_xy_radius": (0.08, 0.065, 0.15),  # m, during the lift the hand moves in x-y towards cubeB but no closer than this to its centre
    "lift_xy_start": (0.01, 0.005, 0.03),  # m above cubeA's grasp height from which the lift may move in x-y (cubeA off the table)
}
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025
FINGER_REACH = 0.058  # m, from the grasp centre to the middle of an open finger pad along the closing axis
ROTATE_Z = TABLE_Z + 0.06  # m, eef height above which the hand may turn (open fingertips clear cubeB's top)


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
            "gripper_q": float(obs.gripper_qpos[0]),
            "eef_quat": obs.eef_quat,
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.prev_q = 0.0
        self.best_z = np.inf
        self.stall = 0
        self.yaw0 = None
        self.yaw_target = None
        self.axis_set = False
        self.close_steps = 0

    def move(self, eef, target, gripper, min_down=0.0):
        raw = np.zeros(7)
        raw[:3] = np.clip(P["gain"] * (np.asarray(target) - eef), -1.0, 1.0)
        if min_down > 0.0 and raw[2] < 0.0:
            # Keep at least min_down of downward action to the end (no slow proportional tail).
            raw[2] = min(float(raw[2]), -float(min_down))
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

    def descent_stalled(self, z):
        """True once the hand has gone stall_steps steps without getting 1 mm lower."""
        if z < self.best_z - 0.001:
            self.best_z, self.stall = z, 0
        else:
            self.stall += 1
        return self.stall > P["stall_steps"]

    def yaw_error(self, f):
        if self.yaw_target is None:
            return 0.0
        return abs(wrap_angle(gripper_yaw(np.asarray(f["eef_quat"], dtype=float)) - self.yaw_target))

    def choose_yaw(self, a, b):
        """The grasp yaw: the hand's own, or turned 90 degrees when cubeB sits where a finger comes down."""
        if self.yaw0 is None:
            return None
        d = (b - a)[:2]

        def clearance(yaw):
            u = np.asarray(finger_axis(yaw), dtype=float)[:2]
            s = abs(float(d[0] * u[0] + d[1] * u[1]))
            t = abs(float(d[1] * u[0] - d[0] * u[1]))
            return max(abs(s - FINGER_REACH), t)

        home, turned = self.yaw0, float(wrap_angle(self.yaw0 + np.pi / 2))
        if clearance(home) < P["finger_clearance"] and clearance(turned) > clearance(home):
            return turned
        return home

    def get_action(self, f):
        quat = f.get("eef_quat")
        if self.yaw0 is None and quat is not None:
            self.yaw0 = float(gripper_yaw(np.asarray(quat, dtype=float)))
        action = self.policy(f)
        # Only a turned grasp steers the hand's orientation; otherwise no rotation is ever sent.
        if (
            self.yaw_target is not None
            and quat is not None
            and self.phase not in ("descend", "grasp")
            and float(f["eef_pos"][2]) > ROTATE_Z
        ):
            rot = orientation_action(np.asarray(quat, dtype=float), down_orientation(self.yaw_target), P["yaw_gain"])
            action[3:6] = [float(r) for r in rot]
        return action

    def policy(self, f):
        eef = np.asarray(f["eef_pos"])
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"])
        if self.phase == "reach":
            if not self.axis_set:
                yaw = self.choose_yaw(a, b)
                if yaw is not None and (self.yaw_target is not None or abs(wrap_angle(yaw - self.yaw0)) > 0.1):
                    self.yaw_target = yaw
                self.axis_set = True
            target = a + np.array([0.0, 0.0, P["hover_height"]])
            if (
                np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]
                and target[2] - 0.01 < eef[2] < target[2] + max(0.01, P["hover_z_slack"])
                and self.yaw_error(f) < P["yaw_tolerance"]
            ):
                self.phase = "descend"
                self.best_z, self.stall = np.inf, 0
                self.close_steps = 0
            return self.move(eef, target, -1.0)
        if self.phase == "descend":
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            # Aim a little below the grasp height so the hand keeps its speed to the end, and close
            # as soon as it is within 4 mm above the grasp height (one-sided: it cannot skip past).
            aim = target - np.array([0.0, 0.0, P["descend_overshoot"]])
            # Once the open fingertips are well below cubeA's top (and cubeB's), start closing on the
            # way down; those close steps count towards the grasp.
            closing = eef[2] < target[2] + P["preclose_height"]
            if closing:
                self.close_steps += 1
                self.prev_q = float(f["gripper_q"])
            if eef[2] < target[2] + 0.004:
                self.phase, self.timer = "grasp", self.close_steps
                return self.hold(1.0)
            elif self.descent_stalled(eef[2]):
                base = self.yaw_target if self.yaw_target is not None else self.yaw0
                if eef[2] > target[2] + P["blocked_height"] and base is not None and self.close_steps == 0:
                    # A finger came down on something (cubeB): rise, turn the fingers 90 degrees, retry.
                    self.yaw_target = float(wrap_angle(base + np.pi / 2))
                    self.phase = "reach"
                else:
                    # Stalled just above the grasp height (or already closing): close here.
                    self.phase, self.timer = "grasp", self.close_steps
            return self.move(eef, aim, 1.0 if closing else -1.0, P["descend_min_speed"])
        q = f["gripper_q"]
        if self.phase == "grasp":
            self.timer += 1
            # Lift as soon as the fingers have stopped moving on the cube (or at the old fixed wait).
            settled = self.timer >= P["grasp_min_steps"] and q > 0.2 and abs(q - self.prev_q) < P["settle_rate"]
            self.prev_q = q
            if self.timer > P["grasp_steps"] or settled:
                self.phase = "lift"
            return self.hold(1.0)
        if self.phase in ("lift", "carry") and q > P["miss_qpos"]:
            # The fingers closed on nothing (or cubeA slipped out): open, back off to look again, retry.
            self.phase, self.timer = "recover", 0
            self.axis_set = False
        if self.phase == "lift":
            # cubeA's bottom clears cubeB's top from carry_start_z on; the carry keeps climbing.
            if eef[2] > min(P["carry_start_z"], P["carry_height"] - 0.01):
                self.phase = "carry"
            # Aim above the carry height so the lift stays at full speed up to the handover.
            lift_z = max(P["lift_aim_height"], P["carry_height"])
            goal = np.array([eef[0], eef[1], lift_z])
            # Once cubeA is off the table, start the trip to cubeB during the climb, but only up to a
            # ring around cubeB wide enough that the low cubeA and fingers cannot touch it.
            d = (eef - b)[:2]
            dist = float(np.linalg.norm(d))
            if eef[2] > a[2] + P["lift_xy_start"] and dist > P["lift_xy_radius"]:
                goal[:2] = b[:2] + d * (P["lift_xy_radius"] / dist)
            return self.move(eef, goal, 1.0)
        if self.phase == "carry":
            target = np.array([b[0], b[1], P["carry_height"]])
            if np.linalg.norm((target - eef)[:2]) < P["place_start_xy"]:
                # Proportional motion runs in a straight line to the place target, so cubeA's bottom
                # never dips below cubeB's top before it is over it: the place can start early.
                self.phase = "place"
                self.best_z, self.stall = np.inf, 0
                # cubeA's centre rests half its size above cubeB's top face.
                self.place_target = np.array([b[0], b[1], b[2] + HALF_B + HALF_A + P["place_clearance"]])
            return self.move(eef, target, 1.0)
        if self.phase == "place":
            # Head for a point place_overshoot below the rest height (no slow proportional tail);
            # release on reaching the rest height over cubeB, or once the descent has stalled low
            # down because cubeA already rests on cubeB (a long stall releases at any height).
            aim = self.place_target - np.array([0.0, 0.0, P["place_overshoot"]])
            xy_err = float(np.linalg.norm((self.place_target - eef)[:2]))
            low = eef[2] < self.place_target[2] + P["stall_release_height"]
            stalled = self.descent_stalled(eef[2])
            arrived = eef[2] < self.place_target[2] + 0.004 and xy_err < P["place_xy_tolerance"]
            if arrived or (stalled and (low or self.stall > 2 * P["stall_steps"])):
                self.phase, self.timer = "release", 0
            return self.move(eef, aim, 1.0, P["place_min_speed"])
        if self.phase == "recover":
            # Far from cubeA, high and open, the Vision looks again; then grasp anew from reach.
            self.timer += 1
            view = np.array([a[0] - P["view_offset"], a[1], P["view_height"]])
            if self.timer > P["recover_steps"] and np.linalg.norm((view - eef)[:2]) < 0.02:
                self.phase = "reach"
            return self.move(eef, view, -1.0)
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
