"""Runs the whole horizon on any task: circles the hand slowly at its start height (away from the robot's
base), looks at the camera every few steps, and sends 7 numbers (gripper toggling) or 6 when the task
has no gripper (its `gripper_qpos` is empty), for each arm (two on two-arm tasks)."""

import math

STRATEGY = "circle the hand in place and look now and then"
PARAMS = {"radius": (0.05, 0.0, 0.1), "period": (80, 20, 200), "look_every": (25, 1, 100)}
P = {name: spec[0] for name, spec in PARAMS.items()}


class Vision:
    def reset(self, camera):
        self.brightness = 0.0

    def __call__(self, obs):
        if obs.step % P["look_every"] == 0:
            self.brightness = float(obs.rgb.mean()) + float(obs.depth.min())
        return {"eef_pos": obs.eef_pos, "step": obs.step, "gripper": len(obs.gripper_qpos) > 0, "arms": len(obs.arms)}


class Controller:
    def reset(self):
        self.phase = "sweep"

    def get_action(self, features):
        step = features["step"]
        angle = 2 * math.pi * step / P["period"] + math.pi  # the circle's centre is 5 cm further from the base
        speed = 2 * math.pi * P["radius"] / P["period"] / 0.012  # action units: about 1.2 cm per step at 1.0
        motion = [-speed * math.sin(angle), speed * math.cos(angle), 0.0, 0.0, 0.0, 0.0]
        if features["gripper"]:
            motion = motion + [1.0 if (step // 50) % 2 else -1.0]
        return motion * features["arms"]
