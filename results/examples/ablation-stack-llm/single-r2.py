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

import math

from evo_aor.vision import (
    backproject_mask,
    finger_axis,
    green_mask,
    gripper_yaw,
    largest_component,
    orientation_action,
    param_values,
    quat_to_matrix,
    red_mask,
    rotation_vector,
    wrap_angle,
    yaw_matrix,
)

STRATEGY = "centred top-down place that turns the gripper about the vertical so the fingers close across the cubeA->cubeB line when cubeB would be under a finger, with stall exits for descend (re-yaw) and place (release), a settle-triggered grasp whose finger closure starts about 3 cm above the grasp height, a cone-gated lift whose clearance over cubeB falls with the horizontal distance to cubeB so the carry starts lower when cubeB is far, funnel reach and carry, a square-root braking speed profile, and a moving release that starts opening the fingers straight from the carry near cubeB's centre"

PARAMS = {
    "hover_height": (0.08, 0.04, 0.15),  # m above cubeA's centre before descending
    "gain": (10.0, 4.0, 20.0),  # action per metre of position error
    "smoothing": (0.5, 0.2, 1.0),  # EMA weight of the new action
    "xy_tolerance": (0.006, 0.002, 0.015),  # m, alignment before descending
    "grasp_z_offset": (0.0, -0.01, 0.015),  # m, eef height relative to cubeA's centre at grasp
    "grasp_steps": (15, 5, 30),  # steps holding still while the fingers close
    "carry_height": (0.93, 0.9, 1.05),  # m, height of the carry to cubeB
    "grasp_min_steps": (8, 4, 15),  # steps of closing before a settled closure may end the grasp
    "grasp_settle": (3, 1, 6),  # consecutive steps of unchanged finger angle that mean the grip is set
    "place_clearance": (0.004, 0.0, 0.02),  # m, cubeA's bottom above cubeB's top at release
    "release_steps": (10, 4, 30),
    "retract_height": (0.1, 0.05, 0.2),
    "clear_along": (0.10, 0.07, 0.14),  # m, |B-A| along the finger axis below which a pad may hit cubeB
    "clear_across": (0.05, 0.03, 0.07),  # m, |B-A| across the finger axis below which a pad may hit cubeB
    "rot_gain": (0.6, 0.2, 1.5),  # rotation action per radian of orientation error
    "yaw_tolerance": (0.08, 0.03, 0.2),  # rad, orientation error allowed before descending
    "stall_steps": (15, 5, 40),  # steps without 1 mm of downward progress that count as a stall
    "place_stall_margin": (0.03, 0.01, 0.05),  # m above the place target within which a stall releases
    "min_action": (0.2, 0.0, 0.3),  # smallest translation action while outside the deadband (0 = pure proportional)
    "deadband": (0.003, 0.002, 0.006),  # m of position error below which the command stays proportional
    "lift_clear": (0.02, 0.01, 0.06),  # m, cubeA's bottom above cubeB's top before the carry may move sideways
    "funnel_slope": (1.0, 0.7, 3.0),  # m of height above the place height allowed per m of horizontal distance to cubeB
    "funnel_radius": (0.005, 0.0, 0.015),  # m, horizontal distance to cubeB within which the carry targets the place height
    "reach_slope": (3.0, 2.0, 6.0),  # m of height above the grasp height allowed per m of horizontal distance to cubeA (reach funnel)
    "reach_radius": (0.004, 0.0, 0.01),  # m, horizontal distance to cubeA within which the reach targets the grasp height
    "preclose_height": (0.03, 0.0, 0.045),  # m above the grasp height below which the fingers start closing during the descent (0 = only at the grasp); ~3 cm lets the ~9-step closure overlap the final descent while the fingertips (0.9 cm below the eef) are still above cubeA's top
    "preclose_xy": (0.010, 0.003, 0.015),  # m, horizontal distance to cubeA within which the pre-close may start (open pads leave ~2.5 cm each side of cubeA for the first closing steps)
    "brake_distance": (0.05, 0.03, 0.3),  # m of remaining distance at which the square-root braking command reaches 1.0 (larger = gentler, 0.3 ~ the parent's linear profile)
    "release_lead": (0.025, 0.004, 0.04),  # m above the place target within which a near-centred carry/place starts opening the fingers while the hand keeps descending (the ~4-step opening lag overlaps the last centimetres)
    "release_xy": (0.012, 0.004, 0.02),  # m, horizontal distance of the hand from cubeB's centre within which the moving release may start (the hand keeps centring while the fingers open)
    "lift_radius": (0.08, 0.065, 0.12),  # m, hand-to-cubeB horizontal distance beyond which cubeA and the fingers cannot overlap cubeB's footprint (circumscribed footprints touch at ~0.064 m)
    "lift_slope": (0.8, 0.0, 1.5),  # m of lift clearance waived per m of horizontal distance to cubeB beyond lift_radius (0 = the parent's fixed clearance)
    "lift_floor": (0.01, 0.0, 0.03),  # m, cubeA's bottom above the table before the carry may move sideways, whatever the distance
}


def half_turn(angle):
    """The angle modulo pi, in [-pi/2, pi/2): the finger axis is symmetric under a half turn."""
    return wrap_angle(2.0 * angle) / 2.0
P = param_values(PARAMS)

TABLE_Z = 0.8
HALF_A = 0.02
HALF_B = 0.025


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
            "eef_quat": obs.eef_quat,
            "gripper": float(obs.gripper_qpos[0]),
        }


class Controller:
    def reset(self):
        self.phase = "reach"
        self.timer = 0
        self.last = np.zeros(7)
        self.last[6] = -1.0
        self.place_target = None
        self.R0 = None
        self.u0 = None
        self.q = None
        self.target_R = None
        self.yaw_offset = 0.0
        self.decided = False
        self.flips = 0
        self.best_z = 10.0
        self.stall = 0
        self.prev_grip = None
        self.still = 0
        self.closing = False
        self.close_steps = 0
        self.release_moving = False

    def set_yaw(self, delta):
        """Hold the start orientation turned by delta about the world vertical."""
        self.yaw_offset = delta
        self.target_R = yaw_matrix(delta) @ self.R0

    def aligned(self):
        if self.target_R is None or self.q is None:
            return True
        err = rotation_vector(self.target_R @ quat_to_matrix(self.q).T)
        return float(np.linalg.norm(err)) < P["yaw_tolerance"]

    def start_stall(self, eef):
        self.best_z = float(eef[2])
        self.stall = 0

    def grip_command(self, eef, a):
        """Latch the fingers closed once the aligned hand is low around cubeA (the pads already beside it)."""
        if not self.closing and P["preclose_height"] > 0.0:
            grasp_z = a[2] + P["grasp_z_offset"]
            if (
                eef[2] < grasp_z + P["preclose_height"]
                and float(np.linalg.norm((a - eef)[:2])) < P["preclose_xy"]
                and self.aligned()
            ):
                self.closing = True
        if self.closing:
            self.close_steps += 1
            return 1.0
        return -1.0

    def track_grip(self, g):
        """Count consecutive steps of an unchanged, partly closed finger angle (the pads resting on cubeA)."""
        if g is not None and self.prev_grip is not None and g > 0.2 and abs(g - self.prev_grip) < 0.005:
            self.still += 1
        else:
            self.still = 0
        if g is not None:
            self.prev_grip = g

    def stalled(self, eef):
        if eef[2] < self.best_z - 0.001:
            self.best_z = float(eef[2])
            self.stall = 0
        else:
            self.stall += 1
        return self.stall > P["stall_steps"]

    def move(self, eef, target, gripper):
        raw = np.zeros(7)
        err = np.asarray(target, dtype=float) - eef
        trans = P["gain"] * err
        size = float(np.linalg.norm(trans))
        dist = float(np.linalg.norm(err))
        if dist > P["deadband"] and size > 1e-9:
            # square-root braking profile (constant deceleration): the command falls with the square
            # root of the remaining distance instead of linearly, never below the proportional command
            # nor the constant-speed floor, so the approach stays fast until its last millimetres
            want = max(size, math.sqrt(dist / P["brake_distance"]), P["min_action"])
            trans = trans * (want / size)
        raw[:3] = np.clip(trans, -1.0, 1.0)
        if self.target_R is not None and self.q is not None:
            raw[3:6] = np.asarray(orientation_action(self.q, self.target_R, P["rot_gain"]), dtype=float)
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
        eef = np.asarray(f["eef_pos"])
        if f["cubeA_pos"] is None or f["cubeB_pos"] is None:
            return self.hold(-1.0)
        a, b = np.asarray(f["cubeA_pos"]), np.asarray(f["cubeB_pos"])
        self.q = np.asarray(f["eef_quat"], dtype=float)
        if self.R0 is None:
            self.R0 = quat_to_matrix(self.q)
            axis = np.asarray(finger_axis(gripper_yaw(self.q)), dtype=float)
            self.u0 = axis[:2] / max(float(np.linalg.norm(axis[:2])), 1e-9)
        if not self.decided:
            self.decided = True
            d = (b - a)[:2]
            u = self.u0
            v = np.array([-u[1], u[0]])
            if abs(float(d @ u)) < P["clear_along"] and abs(float(d @ v)) < P["clear_across"]:
                # cubeB would be under a finger pad: close the fingers across the A->B line instead
                phi = math.atan2(d[1], d[0]) + math.pi / 2
                theta = math.atan2(u[1], u[0])
                self.set_yaw(half_turn(phi - theta))
        if self.phase == "reach":
            hover = a + np.array([0.0, 0.0, P["hover_height"]])
            target = hover.copy()
            aligned = self.aligned()
            if aligned:
                # funnel: once the yaw is set, the height allowed above the grasp height grows with
                # the horizontal distance to cubeA, capped at the hover height, so the hand lowers
                # while its x-y converges instead of stopping at the hover point first
                grasp_z = a[2] + P["grasp_z_offset"]
                dxy = float(np.linalg.norm((a - eef)[:2]))
                funnel_z = grasp_z + P["reach_slope"] * max(0.0, dxy - P["reach_radius"])
                target[2] = min(hover[2], funnel_z)
            if (
                np.linalg.norm((hover - eef)[:2]) < P["xy_tolerance"]
                and eef[2] < hover[2] + 0.01
                and aligned
            ):
                self.phase = "descend"
                self.start_stall(eef)
            return self.move(eef, target, self.grip_command(eef, a))
        if self.phase == "descend":
            target = a + np.array([0.0, 0.0, P["grasp_z_offset"]])
            stalled = self.stalled(eef)
            grip = self.grip_command(eef, a)
            if self.closing:
                self.track_grip(f.get("gripper"))
            if abs(target[2] - eef[2]) < 0.004 or (self.closing and (self.still >= 1 or stalled)):
                # at the grasp height, or the pre-closed pads already rest on cubeA a few mm higher
                self.phase, self.timer = "grasp", 0
            elif stalled and eef[2] > target[2] + 0.008 and self.flips < 2 and not self.closing:
                # blocked above cubeA (a pad on cubeB or on an edge): go back up and turn a quarter
                self.flips += 1
                self.set_yaw(half_turn(self.yaw_offset + math.pi / 2))
                self.phase = "reach"
            return self.move(eef, target, grip)
        if self.phase == "grasp":
            self.timer += 1
            self.track_grip(f.get("gripper"))
            closed = self.timer + self.close_steps  # closing steps, counting those begun during the descent
            if closed > P["grasp_steps"] or (
                closed >= P["grasp_min_steps"] and self.still >= P["grasp_settle"]
            ):
                self.phase = "lift"
            return self.hold(1.0)
        if self.phase == "lift":
            # cubeA's bottom (eef height less the grasp offset and its half-size) clear of cubeB's top face
            bottom = eef[2] - P["grasp_z_offset"] - HALF_A
            dxy_b = float(np.linalg.norm((b - eef)[:2]))
            # cone: far from cubeB the clearance needed falls with the horizontal distance beyond
            # lift_radius (where neither cubeA nor a finger can overlap cubeB's footprint), because the
            # carry keeps rising towards carry_height while it travels; never below lift_floor over the table
            need = b[2] + HALF_B + P["lift_clear"] - P["lift_slope"] * max(0.0, dxy_b - P["lift_radius"])
            clear = bottom > max(need, TABLE_Z + P["lift_floor"])
            if eef[2] > P["carry_height"] - 0.01 or clear:
                # the carry target keeps z = carry_height, so the hand goes on rising while it travels
                self.phase = "carry"
            return self.move(eef, np.array([eef[0], eef[1], P["carry_height"]]), 1.0)
        if self.phase == "carry":
            # cubeA's centre rests half its size above cubeB's top face.
            place_z = b[2] + HALF_B + HALF_A + P["place_clearance"]
            dxy = float(np.linalg.norm((b - eef)[:2]))
            # funnel: the height allowed above the place height grows with the actual horizontal
            # distance to cubeB, capped at the carry height, so the hand lowers while it travels
            funnel_z = place_z + P["funnel_slope"] * max(0.0, dxy - P["funnel_radius"])
            target = np.array([b[0], b[1], min(P["carry_height"], funnel_z)])
            if dxy < P["release_xy"] and eef[2] - place_z < P["release_lead"]:
                # moving release straight from the carry: cubeB is already under cubeA and the hand is
                # within a few cm of the place height, so start opening and keep moving onto the target
                self.place_target = np.array([b[0], b[1], place_z])
                self.phase, self.timer = "release", 0
                self.release_moving = True
                return self.move(eef, self.place_target, -1.0)
            if np.linalg.norm((target - eef)[:2]) < P["xy_tolerance"]:
                self.phase = "place"
                self.place_target = np.array([b[0], b[1], place_z])
                self.start_stall(eef)
            return self.move(eef, target, 1.0)
        if self.phase == "place":
            stalled = self.stalled(eef)
            # lead release: once cubeA is centred over cubeB and within release_lead of the place
            # height, open while still descending so the finger opening overlaps the last millimetres
            lead = (
                eef[2] - self.place_target[2] < P["release_lead"]
                and float(np.linalg.norm((self.place_target - eef)[:2])) < P["release_xy"]
            )
            arrived = abs(self.place_target[2] - eef[2]) < 0.004
            if lead or arrived or (
                stalled and eef[2] < self.place_target[2] + P["place_stall_margin"]
            ):
                self.phase, self.timer = "release", 0
                # a lead or on-target release keeps moving onto the target while the fingers open; a stall holds
                self.release_moving = bool(lead or arrived)
                if self.release_moving:
                    return self.move(eef, self.place_target, -1.0)
            return self.move(eef, self.place_target, 1.0)
        if self.phase == "release":
            self.timer += 1
            if self.timer > P["release_steps"]:
                self.phase = "retract"
            if self.release_moving:
                return self.move(eef, self.place_target, -1.0)
            return self.hold(-1.0)
        if self.phase == "retract":
            target = self.place_target + np.array([0.0, 0.0, P["retract_height"]])
            if eef[2] > target[2] - 0.01:
                self.phase = "done"
            return self.move(eef, target, -1.0)
        return self.hold(-1.0)
