"""The benchmark script: its input errors, the every-step variant, and (slow) one short run of it all."""

from __future__ import annotations

import pytest
from support import TESTS

from evo_aor.bench import every_step_frames, main
from evo_aor.cli import run_cli
from evo_aor.program import Program


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--program", "/nonexistent.py"], "no such program file"),
        (["--seeds", "8:2"], "bad seed range"),
        (["--workers", "0"], "--workers must be at least 1"),
        (["--render-threads", "many"], "--render-threads must be auto, default or a number"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, message, capsys):
    assert run_cli(main, argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]


def test_the_every_step_variant_reads_a_frame_first_and_is_still_a_valid_program():
    source = Program.from_file(TESTS.parent / "islands" / "stack" / "yaw_aligned.py").source
    variant = every_step_frames(source)
    Program(variant)
    vision_call = variant.split("class Vision")[1].split("def __call__(self, obs):")[1]
    assert vision_call.strip().startswith("obs.frame()")


@pytest.mark.slow
def test_the_benchmark_runs_every_path_on_the_same_trajectories(capsys):
    """The whole benchmark on two short episodes with two workers: every path runs, the three control
    steps follow one trajectory, and the ratios it ends with are printed (their values are not tested)."""
    assert run_cli(main, ["--seeds", "0:2", "--rounds", "1", "--horizon", "40", "--render-threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "same trajectory on all three: yes" in out
    for path in ("ours (lazy frames)", "ours (lazy frames, robosuite step)", "ours (a frame every step)", "naive"):
        line = next(line for line in out.splitlines() if line.startswith(path))
        assert " 80 steps" in line, line  # two episodes of the 40-step horizon, on every path
    assert out.splitlines()[-2].startswith("speedup ") and "physics_over_floor " in out
