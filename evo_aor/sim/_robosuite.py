"""Quiet, version-checked import of robosuite (its import-time warnings are harmless for UR5e)."""

import logging

import evo_aor  # noqa: F401  (sets MUJOCO_GL before mujoco loads)

_HARMLESS = ("robosuite_models", "mink", "private macro", "macro file", "setup_macros", "controller configuration")


class _DropHarmless(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not any(text in message for text in _HARMLESS)


logging.getLogger("robosuite_logs").addFilter(_DropHarmless())

import robosuite  # noqa: E402
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.utils.transform_utils import quat2mat  # noqa: E402

__all__ = ["load_composite_controller_config", "quat2mat", "robosuite"]
