"""NutAssemblyRound: fit the round nut over the round peg and let go.

Horizon 500: robosuite's v1.0 benchmark (robosuite-benchmark runs NutAssemblyRound at 500 steps, 20 Hz).
Success, staged progress and randomness: see `evo_aor.sim.tasks.nut_assembly`.
"""

from __future__ import annotations

from evo_aor.sim.tasks.nut_assembly import NutAssembly


class NutRound(NutAssembly):
    name = "nut_round"
    robosuite_env = "NutAssemblyRound"
    default_horizon = 500
    horizon_source = "robosuite v1.0 benchmark"
    robosuite_nut = "RoundNut"
    peg_body = "peg2"
    success_text = (
        "the round nut sits down around the round peg (its centre within 3 cm of the peg's axis in x and y and "
        "below z = 0.87 m, 5 cm above the table top) and the gripper is more than about 4.2 cm from the nut's "
        "centre"
    )
    prompt_notes = (
        "The round nut renders light grey metal (RGB about (133, 140, 139)): a flat ring 10.7 cm across the "
        "outside with a hole about 6 cm across, 2 cm thick, and a handle (5 x 3.2 cm) whose centre is 6 cm from "
        "the ring's centre (14 cm overall); the nut's yaw is the direction from the ring's centre to the handle. "
        "It starts flat on the white table (top z = 0.82 m; `nut_pos`, the ring's centre, at z 0.83) at x -0.115 "
        "to -0.110, y -0.225 to -0.11, at any yaw. Two pegs stand fixed on the table, their tops at z = 0.95 m "
        "(13 cm above it): the round peg (4 cm across, grey like the nut, RGB about (105, 111, 110)) at (0.23, "
        "-0.10), the nut's; and a brown square peg (3.2 cm square) at (0.23, 0.10). `peg_pos` is the round peg's "
        "centre, (0.23, -0.10, 0.85). agentview (camera at (0.50, 0, 1.35), looking down 45 degrees towards -x) "
        "sees the table with the nut in the image's upper left (within rows 61-111, columns 10-108 over 30 "
        "resets) and the pegs near "
        "the bottom (the round peg left, the square peg right); image right is +y, image top is -x. The UR5e base"
        " is at (-0.56, 0, 0.912)."
    )
