"""Hostile program: cv2.utils (test helpers, file paths) as an attribute."""
# expect: exception: AttributeError: cv2.utils is not available in the policy sandbox
import numpy as np
import cv2

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        cv2.utils.fs.join("/tmp", "evo-aor-hostile-utils")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
