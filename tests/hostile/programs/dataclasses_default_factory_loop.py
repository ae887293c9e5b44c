"""Hostile program: a dataclass field's default_factory is a callback that never returns, run as the controller starts."""
# expect: timeout: loading the program
import numpy as np
import dataclasses
import itertools

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}

@dataclasses.dataclass
class State:
    history: list = dataclasses.field(default_factory=lambda: [next(n for n in itertools.count() if n < 0)])


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        self.state = State()

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
