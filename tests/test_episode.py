"""Episodes: lazy rendering, determinism, sanitised actions, end conditions, frames, JSON."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from support import fixture_program

from evo_aor.runs.rundir import parse_key_frame_file_name
from evo_aor.sandbox.client import PolicyLimits
from evo_aor.sim.episode import run_episode, simulation_for
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import get_task
from evo_aor.workers.pool import Backend, EpisodeJob, run_jobs

SHORT = EpisodeConfig(horizon=30)


def test_a_policy_that_never_looks_causes_no_render():
    outcome = run_episode(fixture_program("blind"), "lift", 0, SHORT)
    assert outcome.steps > 0
    assert outcome.renders == 0


def test_a_policy_that_reads_rgb_and_depth_renders_once_per_step():
    outcome = run_episode(fixture_program("looks_twice"), "lift", 0, EpisodeConfig(horizon=12))
    assert outcome.steps == 12
    assert outcome.renders == 12
    assert outcome.trace[3]["features"]["brightness"] > 0


def test_done_ends_the_episode_as_a_failure():
    outcome = run_episode(fixture_program("blind"), "lift", 0, SHORT)
    down_steps = fixture_program("blind").params["down_steps"][0]
    assert outcome.steps == down_steps + 1
    assert not outcome.success
    assert outcome.final_phase == "done"
    assert "done" in outcome.failure


def test_success_must_hold_then_ends_the_episode():
    outcome = run_episode(fixture_program("grasp"), "lift", 1, EpisodeConfig(horizon=200))
    assert outcome.success and outcome.failure is None
    assert outcome.steps < 200
    assert [phase for _, phase in outcome.phase_log] == ["reach", "descend", "grasp", "lift"]
    assert outcome.best_staged_reward == 1.0
    assert outcome.diagnostics["grasp_steps"] >= 5
    assert all(entry["error_m"]["cube"] < 0.01 for entry in outcome.perception_error)


def test_exceptions_nan_and_out_of_range_actions_are_contained():
    outcome = run_episode(fixture_program("misbehaves"), "lift", 0, EpisodeConfig(horizon=16))
    assert outcome.steps == 16
    assert outcome.exceptions == 8  # odd steps
    assert outcome.first_exception == "ZeroDivisionError: odd step"
    assert "get_action" in outcome.first_traceback and 'raise ZeroDivisionError("odd step")' in outcome.first_traceback
    assert outcome.nonfinite_actions == 4  # steps 0, 4, 8, 12
    assert outcome.clamped_actions == 4  # steps 2, 6, 10, 14
    actions = {entry["step"]: entry["action"] for entry in outcome.trace}
    assert actions[1][:6] == [0.0] * 6  # an exception is a zero-motion step
    assert actions[0][0] == 0.0  # NaN became 0
    assert actions[2][:2] == [1.0, -1.0]  # clamped to the action space
    assert actions[3][6] == 1.0  # the safe stop keeps the gripper's last command


def test_same_program_and_seed_give_the_same_trajectory_with_or_without_frames(tmp_path):
    program = fixture_program("grasp")
    config = EpisodeConfig(horizon=60)
    first = run_episode(program, "lift", 4, config)
    run_episode(program, "lift", 9, config)  # something else in between
    again = run_episode(program, "lift", 4, config, frames_dir=tmp_path)
    assert first.trace == again.trace
    assert first.phase_log == again.phase_log
    other = run_episode(program, "lift", 5, config)
    assert other.trace != first.trace


def test_an_episode_in_a_worker_process_matches_one_in_this_process():
    program = fixture_program("grasp")
    config = EpisodeConfig(horizon=60)
    here = run_episode(program, "lift", 6, config)
    (there,) = run_jobs([EpisodeJob(program.source, "lift", 6, config)], Backend(workers=2))
    assert there.worker_pid != here.worker_pid
    assert there.trace == here.trace


def test_key_frames_are_written_at_phase_changes_and_the_last_step(tmp_path):
    outcome = run_episode(fixture_program("grasp"), "lift", 2, EpisodeConfig(horizon=200), frames_dir=tmp_path)
    whys = [frame["why"] for frame in outcome.key_frames]
    assert whys[0] == "start" and whys[-1] == "last"
    assert whys.count("phase") == len(outcome.phase_log) - 1
    for frame in outcome.key_frames:
        assert set(frame["files"]) == {"agentview", "side"}
        for camera, path in frame["files"].items():
            image = cv2.imread(path)
            assert image is not None and image.shape == (256, 256, 3)
            step, why, _, named_camera = parse_key_frame_file_name(Path(path).name)  # what the report reads
            assert (step, why, named_camera) == (frame["step"], frame["why"], camera)
        assert set(frame["true"]) == {"cube"}
    assert outcome.key_frames[-1]["step"] == outcome.steps


def test_outcome_round_trips_through_json():
    outcome = run_episode(fixture_program("misbehaves"), "lift", 0, EpisodeConfig(horizon=5))
    data = json.loads(outcome.to_json())  # strict JSON: no NaN or Infinity tokens
    assert data["seed"] == 0 and data["exceptions"] == outcome.exceptions
    assert "trace" not in data
    restored = EpisodeOutcome.from_dict(json.loads(outcome.to_json(include_trace=True)))
    assert restored.trace == outcome.trace and restored.phase_log == outcome.phase_log


def test_a_hanging_step_is_killed_and_the_episode_fails_as_timeout():
    header = "    def get_action(self, features):\n"
    source = fixture_program("blind").source.replace(header, header + "        while True:\n            pass\n")
    config = replace(SHORT, limits=PolicyLimits(step_hard_limit_s=0.5))
    outcome = run_episode(source, "lift", 0, config)
    assert outcome.failure_mode == "timeout"
    assert "step 0" in outcome.failure and "killed" in outcome.failure


@pytest.mark.parametrize("task", ["stack", "pick_place_can"])
def test_every_task_runs_an_episode(task):
    outcome = run_episode(fixture_program("blind"), task, 3, SHORT)
    assert outcome.steps > 0 and not outcome.success
    assert set(outcome.initial_object_positions) == {"stack": {"cubeA", "cubeB"}, "pick_place_can": {"can"}}[task]
    assert np.isfinite(outcome.min_eef_target_dist)


@pytest.mark.parametrize("physics", ["lean", "robosuite"])
def test_an_episode_whose_physics_blows_up_ends_as_unstable_physics(physics):
    # MuJoCo resets the simulation itself when it finds NaN or inf; the episode after that follows nothing.
    config = EpisodeConfig(horizon=12, physics=physics)
    sim = simulation_for(get_task("lift"), physics=physics)

    def corrupt(view) -> None:
        if view.step == 3:
            sim.env.sim.data.qvel[:] = np.nan

    outcome = run_episode(fixture_program("grasp"), "lift", 0, config, on_step=corrupt)
    assert outcome.failure_mode == "unstable_physics" and not outcome.success
    assert outcome.steps == 5 and outcome.failure.startswith("step 4: MuJoCo found NaN or inf")
    clean = run_episode(fixture_program("grasp"), "lift", 0, config)  # the next reset starts clean
    assert clean.failure_mode != "unstable_physics" and clean.steps == 12
