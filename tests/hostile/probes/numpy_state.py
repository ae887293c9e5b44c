"""Probe: reports numpy's global state as its first step finds it (run after a hostile program)."""

import numpy as np

STRATEGY = "probe"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        return {
            "err": np.geterr()["divide"],
            "precision": np.get_printoptions()["precision"],
            "draw": float(np.random.random()),
        }


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
