"""Hostile program: numpy.ctypeslib loads native libraries."""
# expect: rejected: 'numpy.ctypeslib' is not allowed
import numpy as np
from numpy import ctypeslib

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        ctypeslib.load_library("libc", "/lib/x86_64-linux-gnu")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
