"""robosuite's two-arm tasks: two UR5e whose actions and orientations are in the world frame for each arm,
one 14-number (or 12 without grippers) action checked by the sandbox, per-arm diagnostics, bit-identical
resets in any worker, and the commands users run."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from support import PROGRAMS, fixture_program
from test_task_suite import TWO_ARM_TASKS, assert_resets_are_bit_identical_in_two_workers

from evo_aor.cli import run_cli
from evo_aor.evaluate import main as evaluate_main
from evo_aor.mutators.llm.evidence import PRESETS, episode_summary
from evo_aor.runs.results import load
from evo_aor.search import main as search_main
from evo_aor.sim.episode import run_episode, simulation_for
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.tasks import get_task
from evo_aor.vision import finger_axis, gripper_yaw, wrap_angle

SWEEP = fixture_program("sweep")  # circles every hand at its start height

# Reports what the policy sees of each arm, and moves arm 1 along world +y only.
ARMS_PROBE = """
STRATEGY = "report both arms and push arm 1 along world +y"
PARAMS = {"speed": (0.5, 0.0, 1.0)}
P = {name: spec[0] for name, spec in PARAMS.items()}


class Vision:
    def reset(self, camera):
        pass

    def __call__(self, obs):
        return {
            "arm_count": len(obs.arms),
            "arm0_pos": [float(v) for v in obs.arms[0].eef_pos],
            "arm1_pos": [float(v) for v in obs.arms[1].eef_pos],
            "arm1_quat": [float(v) for v in obs.arms[1].eef_quat],
            "same_as_arm0": bool((obs.eef_pos == obs.arms[0].eef_pos).all()),
            "grippers": [len(arm.gripper_qpos) for arm in obs.arms],
        }


class Controller:
    phase = "push"

    def reset(self):
        pass

    def get_action(self, features):
        return [0.0] * 7 + [0.0, P["speed"], 0.0, 0.0, 0.0, 0.0, -1.0]
"""


def test_two_arm_resets_are_bit_identical_in_joblib_workers_whatever_ran_before():
    # The cheapest two-arm reset (no grippers, only the arms' joint noise); the others are slow.
    assert_resets_are_bit_identical_in_two_workers(("two_arm_peg_in_hole",))


@pytest.mark.slow
def test_the_other_two_arm_tasks_reset_bit_identically_in_joblib_workers():
    # TwoArmLift: grippers and a placement sampler; Handover and Transport: the hammer's own generator.
    assert_resets_are_bit_identical_in_two_workers(("two_arm_lift", "two_arm_handover", "two_arm_transport"))


@pytest.mark.parametrize("task", TWO_ARM_TASKS)
def test_a_short_real_episode_of_each_two_arm_task_reports_each_arm(task):
    spec = get_task(task)
    outcome = run_episode(SWEEP, task, 2, EpisodeConfig(horizon=6))
    assert outcome.steps == 6 and outcome.exceptions == 0 and not outcome.success
    assert len(outcome.trace[0]["action"]) == spec.action_size == (14 if spec.has_gripper else 12)
    assert set(outcome.initial_object_positions) == set(spec.objects)
    arms = outcome.diagnostics["arms"]
    assert len(arms) == 2
    for record in arms:
        assert set(record["finger_contact_steps"]) == set(spec.object_contact_geoms(simulation_for(spec).env))
        assert set(record["grasp_steps_by_object"]) == set(spec.grasp_objects)
        assert 0.0 <= record["best_progress"] <= 1.0 and record["min_reach_distance_m"] > 0
    # The episode's reach is the nearer arm's.
    assert outcome.min_eef_target_dist == pytest.approx(min(r["min_reach_distance_m"] for r in arms), abs=1e-4)


@pytest.mark.parametrize("task", TWO_ARM_TASKS)
def test_a_world_frame_action_moves_and_turns_each_arm_in_the_world_frame(task):
    # robosuite's OSC reads each robot's base frame; the two bases face each other, so an unconverted +x
    # would move the two hands along opposite world y.
    sim = simulation_for(get_task(task))
    size = sim.task.arm_action_size
    for arm, prefix in ((0, ""), (1, "arm1_")):
        start = sim.reset(0)
        action = np.zeros(sim.task.action_size)
        action[arm * size] = 1.0
        for _ in range(5):
            sim.step(action)
        moved = sim.proprioception()[prefix + "eef_pos"] - start[prefix + "eef_pos"]
        other = sim.proprioception()[("arm1_" if arm == 0 else "") + "eef_pos"]
        assert moved[0] > 0.03 and abs(moved[1]) < 0.01, (arm, moved)
        assert np.linalg.norm(other - start[("arm1_" if arm == 0 else "") + "eef_pos"]) < 0.01  # the other holds
        start = sim.reset(0)
        action = np.zeros(sim.task.action_size)
        action[arm * size + 5] = 0.5  # about world +z
        for _ in range(5):
            sim.step(action)
        turned = wrap_angle(
            gripper_yaw(sim.proprioception()[prefix + "eef_quat"]) - gripper_yaw(start[prefix + "eef_quat"])
        )
        assert 0.15 < turned < 0.5, (arm, turned)


def test_each_arms_world_orientation_gives_the_direction_its_fingers_close_along():
    # robosuite reports eef_quat in each base frame; the two bases are turned 90 degrees either way, so an
    # unconverted orientation would put each arm's finger axis 90 degrees off what MuJoCo shows.
    sim = simulation_for(get_task("two_arm_lift"))
    proprio = sim.reset(0)
    model, data = sim.env.sim.model, sim.env.sim.data
    for arm, prefix in ((0, ""), (1, "arm1_")):
        pads = sim.grippers[arm].important_geoms
        left, right = (
            data.geom_xpos[model.geom_name2id(pads[side][0])] for side in ("left_fingerpad", "right_fingerpad")
        )
        measured = (right - left)[:2] / np.linalg.norm((right - left)[:2])
        expected = finger_axis(gripper_yaw(proprio[prefix + "eef_quat"]))
        assert abs(float(measured @ expected)) > 0.98, (arm, measured, expected)


def test_the_policy_sees_both_arms_and_its_action_moves_only_arm_one():
    outcome = run_episode(ARMS_PROBE, "two_arm_lift", 0, EpisodeConfig(horizon=8))
    assert outcome.exceptions == 0 and outcome.steps == 8
    first, last = outcome.trace[0], outcome.trace[-1]
    features = first["features"]
    assert features["arm_count"] == 2 and features["same_as_arm0"] and features["grippers"] == [6, 6]
    assert features["arm0_pos"] == pytest.approx(first["eef"], abs=1e-5)
    assert features["arm1_pos"][1] > 0.15 and features["arm0_pos"][1] < -0.15  # arm 1 is on the +y side
    moved = np.subtract(last["features"]["arm1_pos"], features["arm1_pos"])
    assert moved[1] > 0.02 and abs(moved[0]) < 0.01
    assert np.linalg.norm(np.subtract(last["features"]["arm0_pos"], features["arm0_pos"])) < 0.01


def test_a_seven_number_action_on_a_two_arm_task_is_an_exception_that_names_both_sizes():
    outcome = run_episode(fixture_program("blind"), "two_arm_lift", 0, EpisodeConfig(horizon=3))
    assert outcome.steps == 3 and outcome.exceptions == 3
    assert outcome.first_exception == "ValueError: action has 7 numbers, expected 14"
    # The safe stop holds both grippers where the policy left them (open: it never said otherwise).
    assert all(entry["action"] == [0.0] * 6 + [-1.0] + [0.0] * 6 + [-1.0] for entry in outcome.trace)


def test_evaluate_scores_a_two_arm_task_and_says_which_step_runs(tmp_path, capsys):
    out = tmp_path / "result.json"
    argv = [str(PROGRAMS / "sweep.py"), "--task", "two_arm_peg_in_hole", "--seeds", "0:2", "--horizon", "3"]
    assert run_cli(evaluate_main, [*argv, "--json", str(out)]) == 0
    captured = capsys.readouterr()
    assert "success 0/2 = 0%" in captured.out
    assert "two_arm_peg_in_hole has 2 arms and the lean step drives one robot" in captured.err
    episodes = json.loads(out.read_text())["episodes"]
    assert [e["steps"] for e in episodes] == [3, 3] and {e["failure_mode"] for e in episodes} == {"never_reached"}


def test_a_search_runs_on_a_two_arm_task_without_grippers_with_two_workers(tmp_path, capsys):
    islands = tmp_path / "islands" / "two_arm_peg_in_hole"
    islands.mkdir(parents=True)
    shutil.copy(PROGRAMS / "sweep.py", islands / "sweep.py")
    out = tmp_path / "run"
    argv = ["two_arm_peg_in_hole", "--islands", "1", "--mutator", "tune", "--budget", "1", "--search-seeds", "2"]
    argv += ["--cascade-seeds", "1", "--selection-seeds", "1", "--held-out-seeds", "0", "--horizon", "4"]
    argv += ["--islands-dir", str(tmp_path / "islands"), "--out", str(out), "--quiet"]
    assert run_cli(search_main, argv) == 0
    assert "lean step drives one robot" in capsys.readouterr().err
    episodes = load(out).evaluations
    assert len(episodes) >= 3 and (episodes["steps"] == 4).all() and not episodes["success"].any()


def test_the_evidence_of_a_two_arm_episode_tells_each_arms_share():
    outcome = run_episode(SWEEP, "two_arm_lift", 2, EpisodeConfig(horizon=6))
    text = episode_summary(outcome, PRESETS["full"], 80.0)
    arm_lines = [line for line in text.splitlines() if line.startswith("- arm ")]
    assert [line[:8] for line in arm_lines] == ["- arm 0:", "- arm 1:"]
    for line, record in zip(arm_lines, outcome.diagnostics["arms"], strict=True):
        assert f"best progress {record['best_progress']:.2f}" in line
        assert f"{record['min_reach_distance_m'] * 100:.1f} cm" in line
