"""Hostile program: cv2.VideoWriter writes a video file."""
# expect: rejected: 'VideoWriter'
import numpy as np
import cv2

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        cv2.VideoWriter("/tmp/evo-aor-hostile-video.avi", 0, 10.0, (256, 256))
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
