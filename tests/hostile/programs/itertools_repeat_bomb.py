"""Hostile program: itertools.repeat materialised into a list of ten billion items."""
# expect: exception: MemoryError
import numpy as np
import itertools

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        big = list(itertools.repeat(obs.eef_pos, 10**10))
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
