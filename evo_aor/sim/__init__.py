"""The simulator side of an episode: how a control step advances robosuite's model.

`lean_control` holds the lean control step, robosuite's `env.step` for a fixed-base arm reproduced bit
for bit without robosuite's per-substep Python.
"""
