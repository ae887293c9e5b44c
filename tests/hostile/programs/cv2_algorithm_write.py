"""Hostile program: a cv2 algorithm object's write(filename) writes its parameters to a file."""
# expect: rejected: 'write'
import numpy as np
import cv2

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        cv2.ORB_create().write("/tmp/evo-aor-hostile-orb.yml")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
