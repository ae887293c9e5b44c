"""What a model sees when it writes a task's first program (a naive founder): `python -m evo_aor.first_prompt`.

    python -m evo_aor.first_prompt TASK --out DIR

writes DIR/prompt.md, the system prompt as a search renders it with the default settings, its "How to
answer" section replaced by one instruction (no parent, no episode yet: write the whole first program),
and DIR/agentview_step0.png, the agentview frame at the start of seed 0. A writer given only these two
files writes the founder as `islands/<task>/first_attempt.py` had theirs written. Nothing is run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from evo_aor.cli import UsageError, run_cli

ANSWER_HEADER = "# How to answer"
FIRST_PROGRAM = (
    "There is no parent program yet and no episode has run. Write the first program for this task: the whole "
    "file, in one go, in the program format above.\nKeep every tunable constant in PARAMS with honest bounds.\n"
)


def first_program_prompt(task_name: str) -> str:
    """The system prompt for `task_name` with the default settings, asking for a first program."""
    from evo_aor.config import make_config
    from evo_aor.mutators.llm.mutator import run_facts_for
    from evo_aor.mutators.llm.prompting import Prompts
    from evo_aor.sim.tasks import get_task

    task = get_task(task_name)
    config = make_config(task=task.name)
    run = run_facts_for(config, how_to_answer="")
    text = Prompts(config.prompts_dir).system(task, run)
    head, found, _ = text.rpartition(ANSWER_HEADER)
    if not found:
        raise UsageError(f"the system prompt has no {ANSWER_HEADER!r} section to replace")
    return f"{head}{ANSWER_HEADER}\n{FIRST_PROGRAM}"


def first_frame(task_name: str):
    """The agentview RGB frame (top-down, uint8) at the start of seed 0."""
    from evo_aor.sim.tasks import AGENT_CAMERA, Simulation, get_task

    simulation = Simulation(get_task(task_name))
    try:
        simulation.reset(0)
        return simulation.render(AGENT_CAMERA)[0].copy()
    finally:
        simulation.renderer.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evo_aor.first_prompt", description=__doc__.splitlines()[0])
    parser.add_argument("task", help="the task whose first program is asked for")
    parser.add_argument("--out", required=True, help="folder for prompt.md and agentview_step0.png")
    args = parser.parse_args(argv)
    prompt, frame = first_program_prompt(args.task), first_frame(args.task)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "prompt.md").write_text(prompt, encoding="utf-8")
    cv2.imwrite(str(out / "agentview_step0.png"), frame[:, :, ::-1])
    print(f"wrote {out / 'prompt.md'} and {out / 'agentview_step0.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
