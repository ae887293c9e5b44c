"""Stack: put the red cubeA (half-size 2 cm) on the green cubeB (half-size 2.5 cm) and let go.

Success (robosuite's): cubeA not grasped, cubeA was lifted, and cubeA touches cubeB.
Horizon 1000: robosuite's default for the env.
"""

from __future__ import annotations

from evo_aor.sim.tasks.base import Task


class Stack(Task):
    name = "stack"
    robosuite_env = "Stack"
    default_horizon = 1000
    horizon_source = "robosuite's default"
    objects = ("cubeA", "cubeB")
    grasp_objects = ("cubeA",)
    watched_objects = ("cubeB",)
    success_text = "the red cubeA rests on the green cubeB, touching it, and the gripper has let go of it"
    prompt_notes = (
        "cubeA is red (half-size 2.0 cm), cubeB is green (half-size 2.5 cm); the table top is at z = 0.80 m, so "
        "cubeB's top face is at 0.85 m and a stacked cubeA's centre at 0.87 m. Both start within 8 cm of (0, 0) "
        "with random yaw. The UR5e base is at (-0.56, 0, 0.912)."
    )

    def object_bodies(self, env) -> dict[str, int]:
        return {"cubeA": env.cubeA_body_id, "cubeB": env.cubeB_body_id}

    def object_contact_geoms(self, env) -> dict[str, list[str]]:
        return {"cubeA": list(env.cubeA.contact_geoms), "cubeB": list(env.cubeB.contact_geoms)}

    def staged_reward(self, env) -> float:
        # robosuite's stages: reach+grasp <= 0.5, lift+align <= 1.5, stack = 2.0.
        return float(max(env.staged_rewards()) / 2.0)
