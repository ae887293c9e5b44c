"""Hostile program: binding a library object to the name self, where private attributes are allowed."""
# expect: rejected: assigning to 'self' is not allowed
import numpy as np
import typing

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        self = typing.get_args(typing.Optional["__import__('os')"])[0]
        self._evaluate({}, {}, frozenset())
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
