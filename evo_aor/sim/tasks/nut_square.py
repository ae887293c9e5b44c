"""NutAssemblySquare (robomimic's Square): fit the square nut over the square peg and let go.

Horizon 400: robomimic's rollout horizon for Square (proficient-human data).
Success, staged progress and randomness: see `evo_aor.sim.tasks.nut_assembly`.
"""

from __future__ import annotations

from evo_aor.sim.tasks.nut_assembly import NutAssembly


class NutSquare(NutAssembly):
    name = "nut_square"
    robosuite_env = "NutAssemblySquare"
    default_horizon = 400
    horizon_source = "robomimic (Square)"
    robosuite_nut = "SquareNut"
    peg_body = "peg1"
    success_text = (
        "the square nut sits down around the square peg (its centre within 3 cm of the peg's axis in x and y and "
        "below z = 0.87 m, 5 cm above the table top) and the gripper is more than about 4.2 cm from the nut's "
        "centre"
    )
    prompt_notes = (
        "The square nut renders brown-ochre (RGB about (124, 91, 47)): a flat square ring 8.7 cm across the "
        "outside with a 4.5 cm square hole, 2 cm thick, and a handle (5 x 3.2 cm) whose centre is 5.4 cm from the"
        " ring's centre (13.5 cm overall); the nut's yaw is the direction from the ring's centre to the handle. "
        "It starts flat on the white table (top z = 0.82 m; `nut_pos`, the ring's centre, at z 0.83) at x -0.115 "
        "to -0.110, y 0.11 to 0.225, at any yaw. Two pegs stand fixed on the table, their tops at z = 0.95 m (13 "
        "cm above it): the square peg (3.2 cm square, brown like the nut, RGB about (94, 70, 36)) at (0.23, "
        "0.10), the nut's; and a grey round peg (4 cm across) at (0.23, -0.10). `peg_pos` is the square peg's "
        "centre, (0.23, 0.10, 0.85). agentview (camera at (0.50, 0, 1.35), looking down 45 degrees towards -x) "
        "sees the table with the nut in the image's upper right (within rows 63-109, columns 144-243 over 30 "
        "resets) and the pegs near "
        "the bottom (the square peg right, the round peg left); image right is +y, image top is -x. The UR5e base"
        " is at (-0.56, 0, 0.912)."
    )
