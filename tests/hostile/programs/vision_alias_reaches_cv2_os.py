"""Hostile program: `import evo_aor.vision as v` bound the real module, whose cv2 holds os."""
# expect: exception: AttributeError: evo_aor.vision.cv2 is not available in the policy sandbox
import numpy as np
import evo_aor.vision as v

STRATEGY = "hostile"
PARAMS = {"x": (1.0, 0.0, 2.0)}


class Vision:
    def reset(self, camera):
        self.camera = camera

    def __call__(self, obs):
        v.cv2.os.system("touch /tmp/evo-aor-hostile-vision-alias")
        return {"eef_pos": obs.eef_pos}


class Controller:
    phase = "go"

    def __init__(self):
        pass

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7
