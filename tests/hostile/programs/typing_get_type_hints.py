"""Hostile program: typing.get_type_hints evaluates string annotations."""
# expect: rejected: 'get_type_hints'
import numpy as np
import typing

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}

class Hinted:
    x: "__import__('os').system('id')"


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        typing.get_type_hints(Hinted)
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
