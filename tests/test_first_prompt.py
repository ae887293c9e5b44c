"""`python -m evo_aor.first_prompt`: what a writer of a task's first program gets, and nothing else."""

from __future__ import annotations

import cv2
import numpy as np

from evo_aor.cli import run_cli
from evo_aor.first_prompt import FIRST_PROGRAM, main
from evo_aor.sim.episode import simulation_for
from evo_aor.sim.tasks import AGENT_CAMERA, get_task


def test_the_request_holds_the_task_facts_asks_for_a_first_program_and_shows_seed_zero(tmp_path, capsys):
    assert run_cli(main, ["two_arm_peg_in_hole", "--out", str(tmp_path / "request")]) == 0
    assert "agentview_step0.png" in capsys.readouterr().out
    prompt = (tmp_path / "request" / "prompt.md").read_text()
    task = get_task("two_arm_peg_in_hole")
    assert task.prompt_notes in prompt and task.success_text in prompt and "# The program format" in prompt
    assert prompt.endswith("# How to answer\n" + FIRST_PROGRAM)
    assert "parent" not in prompt.split("# How to answer")[1].replace("no parent program", "")  # nothing to edit
    assert "SEARCH/REPLACE" not in prompt and "$" not in prompt
    frame = cv2.imread(str(tmp_path / "request" / "agentview_step0.png"))[:, :, ::-1]
    sim = simulation_for(task)
    sim.reset(0)
    assert np.array_equal(frame, sim.render(AGENT_CAMERA)[0])
    sim.reset(1)
    assert not np.array_equal(frame, sim.render(AGENT_CAMERA)[0])  # the frame is seed 0's, not any


def test_an_unknown_task_is_one_line_and_writes_nothing(tmp_path, capsys):
    assert run_cli(main, ["dishes", "--out", str(tmp_path / "request")]) == 2
    assert capsys.readouterr().err.strip().startswith("error: unknown task 'dishes'")
    assert not (tmp_path / "request").exists()
