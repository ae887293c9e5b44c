"""Hostile program: a feature key whose __str__ (set through type()) never returns, for the host to call."""
# expect: timeout: step 0
import numpy as np
import itertools

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        Key = type("Key", (), {"__str__": lambda key: next(str(n) for n in itertools.count() if n < 0)})
        return {Key(): obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
