"""Prompt templates (prompts/*.md, `$name` placeholders) and the system prompt for a task."""

from __future__ import annotations

import inspect
import string
from dataclasses import dataclass
from pathlib import Path

from evo_aor import program as program_module
from evo_aor import vision
from evo_aor.errors import PromptError
from evo_aor.paths import data_dir
from evo_aor.sim.tasks import Task

TEMPLATES = ("system", "reflect", "crossover", "explore", "repair")


class Prompts:
    """The templates of one prompts/ directory."""

    def __init__(self, prompts_dir: str | Path | None = None):
        self.directory = data_dir("prompts", prompts_dir)
        self.templates = {}
        for name in TEMPLATES:
            path = self.directory / f"{name}.md"
            if not path.is_file():
                raise PromptError(f"missing prompt template {path}")
            self.templates[name] = string.Template(path.read_text(encoding="utf-8"))

    def render(self, name: str, **values) -> str:
        try:
            return self.templates[name].substitute({k: str(v) for k, v in values.items()})
        except KeyError as missing:
            raise PromptError(f"template {name}.md needs ${missing.args[0]}") from None

    def system(self, task: Task, run: RunFacts) -> str:
        return self.render(
            "system",
            task_title=task.name,
            robot=robot_text(task),
            arms_text=arms_text(task),
            success_text=task.success_text,
            horizon=run.horizon,
            success_hold_steps=run.success_hold_steps,
            step_budget_ms=f"{run.step_budget_ms:g}",
            step_hard_limit_s=f"{run.step_hard_limit_s:g}",
            objects=", ".join(task.objects),
            task_notes=task.prompt_notes,
            program_format=program_format(task),
            action_size=task.action_size,
            action_text=action_text(task),
            robot_facts=run.robot_facts,
            vision_helpers=vision_helpers(),
            how_to_answer=run.how_to_answer,
        )


@dataclass(frozen=True)
class RunFacts:
    """What the system prompt says of the run rather than the task: its episode settings, the facts
    measured from the robot's models (evo_aor.sim.tasks.facts), and how an answer is given."""

    horizon: int
    success_hold_steps: int
    step_budget_ms: float
    step_hard_limit_s: float
    robot_facts: str
    how_to_answer: str


def vision_helpers() -> str:
    """One line per public helper of evo_aor.vision: its parameters and the first paragraph of its docstring."""
    lines = []
    for name in vision.__all__:
        value = getattr(vision, name)
        if not callable(value):
            lines.append(f"  - `{name} = {value!r}`")
            continue
        parameters = ", ".join(
            p.name if p.default is inspect.Parameter.empty else f"{p.name}={p.default!r}"
            for p in inspect.signature(value).parameters.values()
        )
        summary = " ".join((inspect.getdoc(value) or "").split("\n\n")[0].split())
        lines.append(f"  - `{name}({parameters})`: {summary}")
    return "\n".join(lines)


def program_format(task: Task) -> str:
    """The PROGRAM FORMAT section of evo_aor/program.py's docstring, the format's single source, with
    the task's action (arms, with or without a gripper) filled in."""
    doc = program_module.__doc__ or ""
    start = doc.index("PROGRAM FORMAT")
    section = doc[start:].split("\n", 1)[1].strip("\n")
    return string.Template(section).substitute(program_module.action_format(task.arms, task.has_gripper))


def robot_text(task: Task) -> str:
    """The system prompt's robot: one UR5e, or two facing each other."""
    if task.arms == 1:
        return f"UR5e arm with {task.hand}"
    return f"{task.arms} UR5e arms, each with {task.hand}, facing each other"


def arms_text(task: Task) -> str:
    """What the system prompt adds to the policy's observation on a two-arm task."""
    if task.arms == 1:
        return ""
    return (
        f"; `obs.arms` holds the {task.arms} arms in order (arm 0 first), each with `eef_pos`, `eef_quat` "
        "(world frame) and `gripper_qpos`: `obs.eef_pos`, `obs.eef_quat` and `obs.gripper_qpos` are arm 0's"
    )


def action_text(task: Task) -> str:
    """What follows the rotation in the system prompt's description of an action."""
    arms = (
        f"; on this {task.arms}-arm task that is one arm's {task.arm_action_size} numbers, then the next arm's, arm 0 "
        "first, every arm's in the world frame"
        if task.arms > 1
        else ""
    )
    return arms + _hand_text(task)


def _hand_text(task: Task) -> str:
    if task.has_gripper:
        return (
            ", then the gripper (+1 closes, -1 opens; closing takes about 10-15 steps). NaN or inf become 0; an "
            "exception in a step gives a zero-motion step with the gripper held"
        )
    return (
        ". There is no gripper number: a tool is fixed to the arm. NaN or inf become 0; an exception in a step "
        "gives a zero-motion step"
    )
