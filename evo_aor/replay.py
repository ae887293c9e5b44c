"""An episode as a video: `python -m evo_aor.replay PROGRAM.py|RUN_DIR:PROGRAM_ID --seed N --video out.mp4`.

    python -m evo_aor.replay islands/stack/release_above.py --task stack --seed 3 --video out.mp4
    python -m evo_aor.replay results/<run-id>:17 --seed 10004 --video out.gif [--horizon N] [--fps 20]

Every control step shows agentview beside the diagnostic side view, with the step, the controller's
phase, whether the task's success holds, and its features (shortened) written underneath; the last
frame, held for a second, gives the outcome. MP4 (H.264 through imageio-ffmpeg) or GIF, by the
file's extension. A program from a run is replayed with that run's task, horizon and step budget.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np

from evo_aor.cli import ArgumentParser, UsageError, run_cli
from evo_aor.paths import existing_path
from evo_aor.program import Program
from evo_aor.runs.results import episode_config, load
from evo_aor.runs.rundir import program_file
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig, StepView
from evo_aor.sim.outcome import EpisodeOutcome
from evo_aor.sim.tasks import AGENT_CAMERA, SIDE_CAMERA, TASKS, get_task
from evo_aor.sim.tasks.base import CONTROL_FREQ

FORMATS = (".mp4", ".gif")
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.42
LINE_PX = 16
TEXT_LINES = 4  # step, phase and success, two lines of features
WHITE, GREEN, RED, GREY = (255, 255, 255), (90, 220, 90), (255, 90, 90), (190, 190, 190)


@dataclass(frozen=True)
class ReplayTarget:
    """The program to replay, with the task and episode settings of its run if it comes from one."""

    program: Program
    label: str
    task: str | None = None
    config: EpisodeConfig = EpisodeConfig(record_trace=False)


def resolve(spec: str) -> ReplayTarget:
    """PROGRAM.py, or RUN_DIR:PROGRAM_ID for a program of a run."""
    run_dir, colon, program_id = spec.rpartition(":")
    if not colon or not program_id.isdigit():
        return ReplayTarget(Program.from_file(spec), Path(spec).name)
    if not existing_path(run_dir).is_dir():
        raise UsageError(f"no such run directory: {run_dir}")
    run = load(run_dir)
    ids = set(int(i) for i in run.programs["id"])
    if int(program_id) not in ids:
        known = f"ids {min(ids)}-{max(ids)}" if ids else "it has no programs yet"
        raise UsageError(f"run {run_dir} has no program {program_id} ({known})")
    program = Program.from_file(program_file(run.path, int(program_id)))
    label = f"{run.path.name}:{program_id}"
    return ReplayTarget(program, label, run.config["task"], episode_config(run))


def short_features(features: dict | None, max_items: int = 12) -> list[str]:
    """`name=value` items of a feature dict, numbers rounded and long values cut short."""
    items = []
    for name, value in list((features or {}).items())[:max_items]:
        items.append(f"{name}={_short(value)}")
    return items


def _short(value) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, int | float):
        return f"{value:.3g}"
    if isinstance(value, list | tuple):
        if len(value) <= 4 and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            return "[" + ",".join(f"{v:.3f}" for v in value) + "]"
        return f"[{len(value)} values]"
    if isinstance(value, dict):
        return f"{{{len(value)} keys}}"
    text = str(value)
    return text if len(text) <= 16 else text[:15] + "..."


def _fits(text: str, width: int) -> bool:
    return cv2.getTextSize(text, FONT, FONT_SCALE, 1)[0][0] <= width


def _cut(text: str, width: int) -> str:
    """`text`, shortened with an ellipsis until it fits `width` pixels."""
    if _fits(text, width):
        return text
    while text and not _fits(text + "...", width):
        text = text[:-1]
    return text + "..."


def _wrap(items: list[str], width: int, lines: int) -> list[str]:
    """Items joined into at most `lines` lines that fit `width` pixels; what does not fit is dropped."""
    out = [""]
    for item in items:
        candidate = f"{out[-1]}  {item}" if out[-1] else item
        if _fits(candidate, width):
            out[-1] = candidate
        elif len(out) < lines and _fits(item, width):
            out.append(item)
    return out


def compose(agent: np.ndarray, side: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
    """Both views side by side (RGB), labelled, over a band with up to TEXT_LINES lines of text."""
    views = np.hstack([agent, side])
    band = np.zeros((TEXT_LINES * LINE_PX, views.shape[1], 3), dtype=np.uint8)  # 256 + 64: H.264-friendly
    frame = np.ascontiguousarray(np.vstack([views, band]))
    for x, name in ((0, AGENT_CAMERA), (agent.shape[1], SIDE_CAMERA)):
        cv2.putText(frame, name, (x + 5, 14), FONT, FONT_SCALE, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(frame, name, (x + 5, 14), FONT, FONT_SCALE, WHITE, 1, cv2.LINE_AA)
    for i, (text, colour) in enumerate(lines[:TEXT_LINES]):
        y = views.shape[0] + (i + 1) * LINE_PX - 4
        cv2.putText(frame, _cut(text, frame.shape[1] - 12), (6, y), FONT, FONT_SCALE, colour, 1, cv2.LINE_AA)
    return frame


def _open_writer(path: Path, fps: int):
    if path.suffix.lower() == ".gif":
        return imageio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    return imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=16)


def record(
    target: ReplayTarget, task: str, seed: int, video: str | Path, horizon: int | None = None, fps: int = CONTROL_FREQ
) -> tuple[EpisodeOutcome, int]:
    """Run one episode, writing every step to `video`; returns the outcome and the frames written."""
    task_name = get_task(task).name
    config = target.config if horizon is None else replace(target.config, horizon=horizon)
    total = config.horizon_for(get_task(task_name))
    video = Path(video)
    writer = _open_writer(video, fps)
    written = 0
    last: dict = {}

    def on_step(view: StepView) -> None:
        nonlocal written
        agent, side = view.render(AGENT_CAMERA), view.render(SIDE_CAMERA)
        head = f"{target.label}  {task_name} seed {seed}  step {view.step + 1}/{total}"
        state = (f"phase {view.phase}   success {'holds' if view.success else 'no'}", GREEN if view.success else GREY)
        features = [(line, WHITE) for line in _wrap(short_features(view.features), agent.shape[1] * 2 - 12, 2)]
        writer.append_data(compose(agent, side, [(head, WHITE), state, *features]))
        written += 1
        last.update(agent=agent, side=side, head=head, features=features)

    try:
        outcome = run_episode(target.program, task_name, seed, config, on_step=on_step)
        if last:
            verdict = _verdict(outcome)
            final = compose(last["agent"], last["side"], [(last["head"], WHITE), verdict, *last["features"]])
            for _ in range(fps):  # hold the outcome for a second
                writer.append_data(final)
                written += 1
    finally:
        writer.close()
    if not written:
        video.unlink(missing_ok=True)
        raise UsageError(f"the episode ran no step: {outcome.failure}")
    return outcome, written


def _verdict(outcome: EpisodeOutcome) -> tuple[str, tuple[int, int, int]]:
    if outcome.success:
        return f"SUCCESS after {outcome.steps} steps", GREEN
    return f"FAILED ({outcome.failure_mode}): {outcome.failure}", RED


def _parse_int(text: str, what: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise UsageError(f"bad {what} {text!r}: need an integer >= {minimum}") from None
    if value < minimum:
        raise UsageError(f"bad {what} {text!r}: need an integer >= {minimum}")
    return value


def _parser() -> ArgumentParser:
    parser = ArgumentParser(prog="python -m evo_aor.replay", description=__doc__.splitlines()[0])
    parser.add_argument("program", help="PROGRAM.py, or RUN_DIR:PROGRAM_ID")
    parser.add_argument("--task", help=f"{', '.join(TASKS)} (default: the run's)")
    parser.add_argument("--seed", default="0", help="the episode's seed (default 0)")
    parser.add_argument("--video", required=True, help="output file, .mp4 or .gif")
    parser.add_argument("--horizon", help="control steps (default: the run's, else the task's)")
    parser.add_argument("--fps", default=str(CONTROL_FREQ), help=f"frames per second (default {CONTROL_FREQ})")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    video = Path(args.video)
    if video.suffix.lower() not in FORMATS:
        raise UsageError(f"--video must end in {' or '.join(FORMATS)}, got {args.video}")
    if not video.parent.is_dir():
        raise UsageError(f"no such directory for the video: {video.parent}")
    seed = _parse_int(args.seed, "seed", 0)
    horizon = _parse_int(args.horizon, "horizon", 1) if args.horizon is not None else None
    fps = _parse_int(args.fps, "fps", 1)
    target = resolve(args.program)
    if args.task and target.task and get_task(args.task).name != target.task:
        raise UsageError(f"{target.label} is from a {target.task} run, not {args.task}")
    task = args.task or target.task
    if task is None:
        raise UsageError(f"give --task ({', '.join(TASKS)}) for a program file")
    outcome, frames = record(target, task, seed, video, horizon, fps)
    result = f"success after {outcome.steps} steps" if outcome.success else f"failed: {outcome.failure}"
    print(f"wrote {video}: {frames} frames at {fps} fps; seed {seed} {result}")
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
