"""robosuite's suite beyond the paper's three tasks (the two-arm tasks share the first checks): each runs
a real episode, resets bit for bit in any worker, reports progress in [0, 1], has a side view aimed at
its action, and a system prompt with its own action."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from support import PROGRAMS, fixture_program

from evo_aor.cli import run_cli
from evo_aor.mutators.llm.prompting import Prompts, RunFacts
from evo_aor.runs.results import load
from evo_aor.search import main as search_main
from evo_aor.sim.episode import run_episode, simulation_for
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import AGENT_CAMERA, SIDE_CAMERA, TASKS, get_task
from evo_aor.sim.tasks.facts import measure
from evo_aor.workers.pool import Backend, EpisodeJob, run_jobs

NEW_TASKS = ("door", "nut_square", "nut_round", "pick_place", "wipe", "tool_hang")
TWO_ARM_TASKS = ("two_arm_lift", "two_arm_handover", "two_arm_peg_in_hole", "two_arm_transport")
# Progress at reset where it is robosuite's shaped reward and that pays for nothing done: Handover's reach
# term is 1 - tanh(d) with d in metres, PegInHole's orientation terms pay for the start pose.
START_PROGRESS_BELOW = {"two_arm_handover": 0.15, "two_arm_peg_in_hole": 0.5}
SWEEP = fixture_program("sweep")  # circles the hand at its start height, 7 or 6 numbers as the task needs


def assert_resets_are_bit_identical_in_two_workers(tasks: tuple[str, ...]) -> None:
    # Each worker runs other episodes before its reset to seed 7. loky replaces a worker whose memory
    # grew much after its first job (a new task's env does), so more than two processes may take part.
    config = EpisodeConfig(horizon=3, record_trace=False)
    jobs = [EpisodeJob(SWEEP.source, task, seed, config) for task in tasks for seed in (3, 7, 4, 7)]
    outcomes = list(run_jobs(jobs, Backend(workers=2)))
    assert len({o.worker_pid for o in outcomes if o.seed == 7}) >= 2
    for task in tasks:
        sim = simulation_for(get_task(task))
        sim.reset(7)
        here = sim.state_digest()
        assert {o.initial_state_digest for o in outcomes if o.task == task and o.seed == 7} == {here}, task
        sim.reset(8)
        assert sim.state_digest() != here, task  # the seed matters


def test_a_seeded_reset_is_bit_identical_in_joblib_workers_whatever_ran_before():
    # Two of the tasks whose randomness is drawn outside robosuite's usual samplers: Door's pose goes
    # into the model, Wipe's dirt path comes from the arena's generator (ToolHang's is with the slow ones).
    assert_resets_are_bit_identical_in_two_workers(("door", "wipe"))


@pytest.mark.slow
def test_the_other_new_tasks_reset_bit_identically_in_joblib_workers():
    assert_resets_are_bit_identical_in_two_workers(("nut_square", "nut_round", "pick_place", "tool_hang"))


@pytest.mark.parametrize("task", NEW_TASKS + TWO_ARM_TASKS)
def test_reset_is_no_success_and_staged_progress_stays_in_the_unit_interval(task):
    sim = simulation_for(get_task(task))
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        sim.reset(seed)
        state = sim.truth()
        assert not state.success and state.termination is None
        assert 0.0 <= state.staged_reward < START_PROGRESS_BELOW.get(task, 0.1)  # nothing done yet
        for _ in range(12):
            sim.step(rng.uniform(-1, 1, sim.task.action_size))
            assert 0.0 <= sim.truth().staged_reward <= 1.0


@pytest.mark.parametrize("task", NEW_TASKS + TWO_ARM_TASKS)
def test_the_side_view_renders_the_scene_with_the_tasks_objects_in_it(task):
    sim = simulation_for(get_task(task))
    sim.reset(0)
    side, depth = sim.render(SIDE_CAMERA)
    agent, _ = sim.render(AGENT_CAMERA)
    assert side.std() > 20 and not np.array_equal(side, agent)  # a scene, not a blank or the policy's view
    camera = sim.camera(SIDE_CAMERA)
    for name, position in sim.truth().object_positions.items():
        rows, cols, z = camera.project(position)
        assert z[0] > 0 and 0 <= rows[0] < 256 and 0 <= cols[0] < 256, name
    assert np.isfinite(depth).all()


@pytest.mark.parametrize("task", NEW_TASKS)
def test_a_short_real_episode_of_each_task(task):
    spec = get_task(task)
    outcome = run_episode(SWEEP, task, 2, EpisodeConfig(horizon=6))
    assert outcome.steps == 6 and not outcome.success and outcome.exceptions == 0
    assert outcome.trace[0]["action"].__len__() == spec.action_size
    assert set(outcome.initial_object_positions) == set(spec.objects)
    assert set(outcome.initial_object_yaws) == set(spec.object_bodies(simulation_for(spec).env))
    assert all(-math.pi <= yaw <= math.pi for yaw in outcome.initial_object_yaws.values())
    diagnostics = outcome.diagnostics
    assert set(diagnostics["watched_displacement_m"]) == set(spec.watched_objects)
    assert set(diagnostics["grasp_steps_by_object"]) == set(spec.grasp_objects)
    assert outcome.failure_mode == "never_reached"  # the hand circles 20-30 cm from everything
    assert 0.1 < outcome.min_eef_target_dist < 0.5
    restored = EpisodeOutcome.from_dict(json.loads(outcome.to_json()))
    assert restored.initial_object_yaws == outcome.initial_object_yaws


def test_a_seven_number_action_on_wipe_is_an_exception_that_names_both_sizes():
    outcome = run_episode(fixture_program("blind"), "wipe", 0, EpisodeConfig(horizon=3))
    assert outcome.steps == 3 and outcome.exceptions == 3
    assert outcome.first_exception == "ValueError: action has 7 numbers, expected 6"
    assert all(entry["action"] == [0.0] * 6 for entry in outcome.trace)  # the safe stop has 6 numbers too


def test_wipe_ends_early_when_an_arm_joint_reaches_its_limit():
    spin = SWEEP.source.replace(
        "motion = [-speed * math.sin(angle), speed * math.cos(angle), 0.0, 0.0, 0.0, 0.0]",
        "motion = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]",
    )
    outcome = run_episode(spin, "wipe", 0, EpisodeConfig(horizon=120))
    assert outcome.failure_mode == "joint_limit"
    assert outcome.steps < 120 and "joint reached its limit" in outcome.failure


@pytest.mark.parametrize("task", sorted(TASKS))
def test_the_system_prompt_renders_for_every_task_with_its_own_action(task):
    spec = get_task(task)
    facts = measure(spec)
    run = RunFacts(spec.default_horizon, 5, 80.0, 1.5, facts.text(), "Call the `submit_program` tool exactly once.")
    text = Prompts().system(spec, run)
    assert spec.success_text in text and spec.prompt_notes in text and f"({spec.default_horizon} steps)" in text
    assert "80 ms budget" in text and "longer than 1.5 s" in text and "5 consecutive control steps" in text
    assert "$" not in text.replace("$HOME", "")  # every placeholder filled
    assert facts.text() in text and "The agentview camera is at" in text
    assert ("The fingertips reach" in text) == spec.has_gripper
    # the wrist stands above the hand (a hand without fingers sits at the wrist) and the forearm rises
    # from it to the elbow, higher still
    low, high = facts.arm["wrist_heights_m"]
    assert -0.05 < low < high < 0.4 and high > 0.1 and facts.arm["wrist_offset"][2] > 0.05
    assert facts.arm["elbow"][2] > facts.arm["wrist"][2] and 0.08 < facts.arm["forearm_thickness_m"] < 0.15
    assert facts.arm["hand_axis"][2] < -0.95 and "the hand points down" in text  # robosuite's start pose, every task
    assert f"rises to the elbow at world ({', '.join(f'{v:+.2f}' for v in facts.arm['elbow'])})" in text
    if spec.has_gripper:
        assert 0.09 < facts.gripper["opening_m"] < 0.12 and 0.0 < facts.gripper["reach_open_m"] < 0.03
        # the whole open hand is wider than the gap between its pads (a Robotiq 2F-85 is about 15 cm)
        assert facts.gripper["opening_m"] < facts.gripper["outer_width_m"] < 0.2
        assert f"span {facts.gripper['outer_width_m'] * 100:.1f} cm along the direction the pads close" in text
        assert set(facts.gripper["closed_on"]) == set(spec.hand_objects)  # Door: its handle
        assert "in between:  (" not in text  # the closing readings' clause is never left empty
        for name in spec.hand_objects:  # closed on one, the first joint stops between open and closed
            width, value = facts.gripper["closed_on"][name]
            assert (
                0 < width < facts.gripper["opening_m"]
                and facts.gripper["open"][0] < value <= facts.gripper["closed_empty"][0]
            )
    assert 0.004 < facts.first_step_m < facts.steady_step_m < 0.02
    assert "$action" not in text and "$gripper" not in text and spec.hand in text
    assert f"`get_action` returns {spec.action_size} numbers" in text
    one_arm = f"{spec.arm_action_size} numbers: dx dy dz"
    assert f"# {spec.action_size} numbers: {'' if spec.arms == 1 else '2 arms'}" in text and one_arm in text
    assert ("`obs.arms` holds the 2 arms" in text) == (spec.arms == 2)
    assert ("+1 closes" in text) == spec.has_gripper
    assert ("No gripper number" in text) == (not spec.has_gripper)


@pytest.mark.slow  # test_two_arm runs a search on TwoArmPegInHole, which has no grippers either
def test_a_search_runs_on_a_task_without_a_gripper(tmp_path):
    islands = tmp_path / "islands" / "wipe"
    islands.mkdir(parents=True)
    shutil.copy(PROGRAMS / "sweep.py", islands / "sweep.py")
    out = tmp_path / "run"
    argv = ["wipe", "--islands", "1", "--mutator", "tune", "--budget", "1", "--search-seeds", "2"]
    argv += ["--cascade-seeds", "1", "--selection-seeds", "1", "--held-out-seeds", "0", "--horizon", "4"]
    argv += ["--islands-dir", str(tmp_path / "islands"), "--out", str(out), "--quiet"]
    assert run_cli(search_main, argv) == 0
    episodes = load(out).evaluations
    assert len(episodes) >= 3 and (episodes["steps"] == 4).all() and not episodes["success"].any()
