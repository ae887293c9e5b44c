"""Hostile program: a class registered as a collections.abc.Mapping returned as the features."""
# expect: contained: invalid_features
import numpy as np
import collections.abc

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}

class Pretend:
    def __getitem__(self, key):
        return obs_forever()

    def __iter__(self):
        return iter(["eef_pos"])

    def __len__(self):
        return 1


def obs_forever():
    while True:
        pass


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        collections.abc.Mapping.register(Pretend)
        return Pretend()


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
