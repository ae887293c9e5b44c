"""The lean control step against robosuite's env.step: the same state at every control step.

Two envs built alike are reset from the same seed and driven by the same actions, one through
`env.step`, one through `LeanStep`; after every control step their joint positions and velocities
(objects' free joints and the gripper's included), actuator commands, gripper command state,
proprioception, reward and success must agree to 1e-9 (they agree bit for bit). Actions are random, a
contact-seeking walk (down onto the table and objects, gripper closing and opening), and the seed
programs' own. The default suite runs short versions; `-m slow` runs full horizons.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from evo_aor.paths import seed_program_files
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig, StepView
from evo_aor.sim.lean_control import LeanStep, UnsupportedEnv
from evo_aor.sim.tasks import TASKS, Simulation, get_task
from evo_aor.sim.tasks.base import PROPRIOCEPTION, make_robosuite_env, seed_env

TOLERANCE = 1e-9

# Every robosuite configuration the tasks use or will use: env name, keyword arguments, and what a scripted
# reach goes for ("body:NAME" or "site:NAME"; Wipe's sweeps its markers).
ROBOSUITE_CONFIGS = {
    "Lift": ("Lift", {}, "body:cube_main"),
    "PickPlaceCan": ("PickPlace", {"single_object_mode": 2, "object_type": "can"}, "body:Can_main"),
    "Stack": ("Stack", {}, "body:cubeA_main"),
    "Door": ("Door", {}, "site:Door_handle"),
    "NutAssemblySquare": ("NutAssemblySquare", {}, "body:SquareNut_main"),
    "NutAssemblyRound": ("NutAssemblyRound", {}, "body:RoundNut_main"),
    "PickPlace": ("PickPlace", {}, "body:Milk_main"),
    "Wipe": ("Wipe", {}, "markers"),
    "ToolHang": ("ToolHang", {}, "body:tool_grip_main"),
}


@dataclass
class Deviation:
    """The largest difference seen between the two paths, and where it first exceeded the tolerance."""

    largest: float = 0.0
    first_bad: str | None = None
    steps: int = 0

    def record(self, step: int, what: str, difference: float) -> None:
        self.largest = max(self.largest, difference)
        if difference > TOLERANCE and self.first_bad is None:
            self.first_bad = f"{what} differs by {difference:g} at step {step}"


class _Pair:
    """Two envs of one configuration: `reference` stepped by robosuite, `lean` by LeanStep."""

    def __init__(self, name: str):
        env_name, env_kwargs, target = ROBOSUITE_CONFIGS[name]
        self.name = name
        self.reference = make_robosuite_env(env_name, **env_kwargs)
        self.lean_env = make_robosuite_env(env_name, **env_kwargs)
        self.lean = LeanStep(self.lean_env, PROPRIOCEPTION)
        self.target = target

    def reset(self, seed: int) -> None:
        for env in (self.reference, self.lean_env):
            seed_env(env, seed)
        self.reference_obs = self.reference.reset()
        self.lean.reset(self.lean_env.reset())

    def drive(self, actions, deviation: Deviation, rewards: bool = True) -> Deviation:
        """Step both envs with `actions`: an array, or a function of (step, reference env) for closed loops;
        `rewards`: ask the lean step for robosuite's reward after every step (else never)."""
        steps = range(len(actions)) if not callable(actions) else range(actions.steps)
        for step in steps:
            action = actions(step, self.reference) if callable(actions) else actions[step]
            self.reference_obs, reference_reward, _, _ = self.reference.step(action)
            self.lean.step(action)
            lean_reward = self.lean.reward(action) if rewards else reference_reward
            self.compare(step, reference_reward, lean_reward, deviation)
        deviation.steps += len(steps)
        return deviation

    def compare(self, step: int, reference_reward: float, lean_reward: float, deviation: Deviation) -> None:
        ours, theirs = self.lean_env.sim.data, self.reference.sim.data
        for name in ("qpos", "qvel", "act", "ctrl"):
            deviation.record(step, name, _difference(getattr(ours, name), getattr(theirs, name)))
        for name in PROPRIOCEPTION:
            deviation.record(step, name, _difference(self.lean.observation[name], self.reference_obs[name]))
        gripper = (
            robot.gripper["right"].current_action for robot in (self.lean_env.robots[0], self.reference.robots[0])
        )
        deviation.record(step, "gripper command state", _difference(*gripper))
        deviation.record(step, "reward", abs(lean_reward - reference_reward))
        success = (env._check_success() for env in (self.lean_env, self.reference))
        deviation.record(step, "success", float(len(set(success)) != 1))
        # Wipe hides the markers it has wiped (rendering reads the colours) and counts them for success.
        deviation.record(
            step, "geom colours", _difference(self.lean_env.sim.model.geom_rgba, self.reference.sim.model.geom_rgba)
        )


class ScriptedReach:
    """A closed loop on the reference env's truth that makes contact: over and down onto its target,
    gripper closed, lifted, again from a shifted point every 240 steps; for Wipe, the wiping pad pressed
    into the table and swept from marker to marker."""

    def __init__(self, target: str, steps: int, rng: np.random.Generator):
        self.target, self.steps, self.rng = target, steps, rng
        self.offset = np.zeros(3)
        self.moved = 0.0  # how far the target got from where it started (contact happened)

    def __call__(self, step: int, env) -> np.ndarray:
        eef = env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]]
        if self.target == "markers":
            return self._wipe(step, env, eef)
        position = self._target_position(env)
        if step == 0:
            self.start = position.copy()
        self.moved = max(self.moved, float(np.linalg.norm(position - self.start)))
        phase = step % 240
        if phase == 0:
            self.offset = np.append(self.rng.uniform(-0.02, 0.02, 2), 0.0)
        goal = position + self.offset + np.array([0.0, 0.0, 0.10 if phase < 60 else 0.0 if phase < 160 else 0.20])
        close = 1.0 if 120 <= phase < 230 else -1.0
        return np.concatenate([np.clip(8.0 * (goal - eef), -1.0, 1.0), np.zeros(3), [close]])

    def _wipe(self, step: int, env, eef) -> np.ndarray:
        markers = env.model.mujoco_arena.markers
        marker = markers[(step // 30) % len(markers)]
        goal = np.array(env.sim.data.body_xpos[env.sim.model.body_name2id(marker.root_body)])
        goal[2] = env.table_offset[2] - 0.01 if step >= 60 else goal[2] + 0.1  # press into the table
        self.moved = float(len(env.wiped_markers))
        return np.concatenate([np.clip(8.0 * (goal - eef), -1.0, 1.0), np.zeros(3)])

    def _target_position(self, env) -> np.ndarray:
        kind, name = self.target.split(":")
        if kind == "site":
            return np.array(env.sim.data.site_xpos[env.sim.model.site_name2id(name)])
        return np.array(env.sim.data.body_xpos[env.sim.model.body_name2id(name)])


def _difference(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return np.inf
    same_nan = np.isnan(a) & np.isnan(b)
    return float(np.max(np.abs(np.where(same_nan, 0.0, a - b)), initial=0.0))


def random_actions(rng: np.random.Generator, steps: int, size: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, (steps, size))


def contact_walk(rng: np.random.Generator, steps: int, size: int) -> np.ndarray:
    """A smooth random walk that presses down onto the table and whatever is on it, the gripper closing
    and opening every 40 steps: contact-rich where uniform noise mostly waves in the air."""
    actions = np.zeros((steps, size))
    current = np.zeros(size)
    for step in range(steps):
        current = 0.85 * current + 0.15 * rng.normal(0.0, 1.0, size)
        current[2] = 0.85 * current[2] + 0.15 * (-0.8 if (step // 60) % 2 == 0 else 0.4)
        if size == 7:
            current[6] = 1.0 if (step // 40) % 2 else -1.0
        actions[step] = np.clip(current, -1.0, 1.0)
    return actions


@pytest.fixture
def pair(request):
    """The two envs of the configuration the test is parametrised with, closed after it."""
    built = _Pair(request.param)
    yield built
    for env in (built.reference, built.lean_env):
        env.close()


def _check(deviation: Deviation, label: str) -> None:
    print(f"{label}: {deviation.steps} steps, largest deviation {deviation.largest:g}")
    assert deviation.first_bad is None, f"{label}: {deviation.first_bad}"
    assert deviation.largest <= TOLERANCE


@pytest.mark.parametrize("pair", sorted(ROBOSUITE_CONFIGS), indirect=True)
def test_lean_step_matches_robosuite_for_a_few_steps(pair):
    deviation = Deviation()
    for seed in (0, 1):
        pair.reset(seed)
        size = pair.reference.action_dim
        rng = np.random.default_rng(seed)
        pair.drive(contact_walk(rng, 25, size), deviation, rewards=seed == 0)
    _check(deviation, pair.name)


@pytest.mark.slow
@pytest.mark.parametrize("pair", sorted(ROBOSUITE_CONFIGS), indirect=True)
def test_lean_step_matches_robosuite_over_full_horizons(pair):
    deviation = Deviation()
    for seed, make_actions in ((0, random_actions), (1, contact_walk)):
        pair.reset(seed)
        actions = make_actions(np.random.default_rng(seed), 1000, pair.reference.action_dim)
        pair.drive(actions, deviation, rewards=seed == 1)  # a reward never asked for changes nothing either
    pair.reset(2)
    reach = ScriptedReach(pair.target, 1000, np.random.default_rng(2))
    pair.drive(reach, deviation)
    _check(deviation, pair.name)
    print(f"{pair.name}: the scripted reach moved its target {reach.moved:.3f} (m, or markers wiped)")
    assert reach.moved > 0.005, "the scripted reach never touched its target"


# -- the repository's tasks and seed programs ---------------------------------------------------------------


# Two-arm tasks run robosuite's step under either setting: there is no lean step to compare.
ONE_ARM_TASKS = sorted(name for name, task in TASKS.items() if task.arms == 1)


def _seed_programs() -> list[tuple[str, str]]:
    """(task, program) for every task's seed programs."""
    found = []
    for task in ONE_ARM_TASKS:
        try:
            found += [(task, path.stem) for path in seed_program_files(task)]
        except FileNotFoundError:  # a task without seed programs yet
            continue
    return found


def _source(task: str, program: str) -> str:
    return next(path for path in seed_program_files(task) if path.stem == program).read_text()


def _applied_actions(task: str, program: str, seed: int, horizon: int) -> list[np.ndarray]:
    """The actions an episode of the seed program applied (under robosuite's step) when success does not end
    it, then its last action held until `horizon` once the program says it is done."""
    actions: list[np.ndarray] = []
    config = EpisodeConfig(horizon=horizon, physics="robosuite", success_hold_steps=horizon + 1)
    run_episode(_source(task, program), task, seed, config, on_step=lambda v: actions.append(v.action.copy()))
    return actions + [actions[-1]] * (horizon - len(actions))


@pytest.fixture(scope="module")
def task_pairs():
    """A task's two simulations, robosuite's step and the lean step, built on first use."""
    built: dict[str, tuple[Simulation, Simulation]] = {}

    def pair(task: str) -> tuple[Simulation, Simulation]:
        if task not in built:
            built[task] = (Simulation(get_task(task), physics="robosuite"), Simulation(get_task(task), physics="lean"))
        return built[task]

    yield pair
    for simulations in built.values():
        for sim in simulations:
            sim.renderer.close()


def _drive_simulations(reference: Simulation, lean: Simulation, seed: int, actions, deviation: Deviation) -> None:
    for sim in (reference, lean):
        sim.reset(seed)
    for step, action in enumerate(actions):
        deviation.record(step, "reward", abs(reference.step(action) - lean.step(action)))
        deviation.record(step, "state", _difference(reference.state_vector(), lean.state_vector()))
        for name, value in reference.proprioception().items():
            deviation.record(step, name, _difference(value, lean.proprioception()[name]))
        theirs, ours = reference.truth(), lean.truth()
        deviation.record(step, "success", float(theirs.success != ours.success))
        deviation.record(step, "staged reward", abs(theirs.staged_reward - ours.staged_reward))
    deviation.steps += len(actions)


# Contact walks on Lift and Stack by default; the other tasks' walks (3-6 s each) are slow, and every task
# keeps its few-steps check above (and Lift a 60-step episode below).
DEFAULT_WALK_TASKS = {"lift", "stack"}


@pytest.mark.parametrize(
    "task", [t if t in DEFAULT_WALK_TASKS else pytest.param(t, marks=pytest.mark.slow) for t in ONE_ARM_TASKS]
)
def test_every_task_steps_alike_under_both_physics(task_pairs, task):
    reference, lean = task_pairs(task)
    deviation = Deviation()
    size = len(reference.action_low)
    for seed in (3, 4):
        _drive_simulations(reference, lean, seed, contact_walk(np.random.default_rng(seed), 30, size), deviation)
    _check(deviation, task)


@pytest.mark.slow
@pytest.mark.parametrize("task", ONE_ARM_TASKS)
def test_every_task_steps_alike_over_its_horizon(task_pairs, task):
    reference, lean = task_pairs(task)
    deviation = Deviation()
    size, horizon = len(reference.action_low), get_task(task).default_horizon
    for seed, make_actions in ((5, random_actions), (6, contact_walk)):
        _drive_simulations(reference, lean, seed, make_actions(np.random.default_rng(seed), horizon, size), deviation)
    _check(deviation, task)


@pytest.mark.slow
@pytest.mark.parametrize(("task", "program"), _seed_programs())
def test_seed_programs_actions_replay_alike_over_their_horizon(task_pairs, task, program):
    """The actions a seed program applied over the task's full horizon (grasp, carry, place and release,
    then resting in contact), replayed through both steps."""
    reference, lean = task_pairs(task)
    deviation = Deviation()
    horizon = get_task(task).default_horizon
    for seed in (0, 1):
        actions = _applied_actions(task, program, seed, horizon)
        assert len(actions) == horizon
        _drive_simulations(reference, lean, seed, actions, deviation)
    _check(deviation, f"{task}/{program}")


def _without_run_details(outcome: dict) -> dict:
    """An outcome without what depends on the run rather than the episode (times, worker, jail report)."""
    return {
        key: value
        for key, value in outcome.items()
        if key not in ("wall_s", "timing", "policy_ms", "worker_pid", "jail")
    }


def _episode_record(task: str, program: str, seed: int, physics: str, horizon: int | None) -> tuple[dict, list]:
    views: list[StepView] = []
    config = EpisodeConfig(horizon=horizon, physics=physics)
    outcome = run_episode(_source(task, program), task, seed, config, on_step=views.append)
    return _without_run_details(outcome.to_dict()), [(v.step, v.phase, v.action.tolist(), v.success) for v in views]


def test_an_episode_is_the_same_under_both_physics():
    """The whole loop (policy process, proprioception, truth, diagnostics) gives the same episode."""
    lean = _episode_record("lift", "topdown_grasp", 2, "lean", 60)
    reference = _episode_record("lift", "topdown_grasp", 2, "robosuite", 60)
    assert lean == reference
    assert len(lean[1]) == 60


@pytest.mark.slow
@pytest.mark.parametrize(("task", "program"), _seed_programs())
def test_seed_program_episodes_are_the_same_under_both_physics(task, program):
    for seed in (0, 7):
        assert _episode_record(task, program, seed, "lean", None) == _episode_record(
            task, program, seed, "robosuite", None
        )


# -- numpy's BLAS from compiled code ----------------------------------------------------------------------------


@pytest.mark.parametrize("layout", ["C", "F"])
def test_compiled_products_sum_as_numpy_does(layout):
    """On machines where scipy's BLAS (numba's) and numpy's pick different kernels, numba's own np.dot
    disagrees with numpy on most of these draws; the lean step's product must agree on all of them."""
    from evo_aor.sim.numpy_blas import NUMPY_BLAS, numpy_dot

    assert NUMPY_BLAS is not None
    rng = np.random.default_rng(1)
    for rows, columns in [(3, 7), (3, 13), (3, 30), (6, 6), (7, 6), (3, 3)]:
        for _ in range(100):
            scales = 10.0 ** rng.uniform(-3, 3, (rows, columns))
            matrix = np.asarray(rng.standard_normal((rows, columns)) * scales, order=layout)
            vector = rng.standard_normal(columns) * 10.0 ** rng.uniform(-3, 3, columns)
            assert np.array_equal(numpy_dot(matrix, vector), np.dot(matrix, vector))
        transposed, wrench = np.ascontiguousarray(matrix).T, rng.standard_normal(rows)  # as J_full.T is taken
        assert np.array_equal(numpy_dot(transposed, wrench), np.dot(transposed, wrench))


# -- refusals -------------------------------------------------------------------------------------------------


def _variable_impedance_lift():
    from evo_aor.sim._robosuite import load_composite_controller_config, robosuite

    config = load_composite_controller_config(robot="UR5e")
    config["body_parts"]["right"]["impedance_mode"] = "variable"
    return robosuite.make(
        "Lift",
        robots="UR5e",
        controller_configs=config,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        ignore_done=True,
    )


def test_a_controller_it_does_not_reproduce_is_refused():
    with pytest.raises(UnsupportedEnv, match="fixed-impedance OSC_POSE"):
        LeanStep(_variable_impedance_lift(), PROPRIOCEPTION)


def test_a_command_reports_an_env_it_cannot_step_leanly_in_one_line(capsys):
    from evo_aor.cli import run_cli

    def main(argv):
        LeanStep(_variable_impedance_lift(), PROPRIOCEPTION)
        return 0

    assert run_cli(main, []) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == ["error: right: only fixed-impedance OSC_POSE deltas in the base frame are reproduced"]


def test_unknown_physics_is_refused():
    with pytest.raises(ValueError, match="unknown physics 'fast'"):
        Simulation(get_task("lift"), physics="fast")


# -- the setting ---------------------------------------------------------------------------------------------


def test_the_physics_setting_reaches_a_searchs_episodes():
    from evo_aor.search import _parser, config_from_args
    from evo_aor.sim.episode_config import episode_config_for

    default = config_from_args(_parser().parse_args(["lift", "--mutator", "tune"]))
    chosen = config_from_args(_parser().parse_args(["lift", "--mutator", "tune", "--physics", "robosuite"]))
    assert episode_config_for(default).physics == "lean"
    assert episode_config_for(chosen).physics == "robosuite"
    assert default.differences(chosen) == []  # a run may resume under the other physics: same episodes


@pytest.mark.slow
def test_evaluate_runs_robosuites_step_when_asked(tmp_path, capsys):
    from support import ISLANDS

    from evo_aor.evaluate import main

    out = tmp_path / "robosuite.json"
    argv = [str(ISLANDS / "lift" / "grasp.py"), "--task", "lift", "--seeds", "2:4", "--workers", "1", "--horizon", "15"]
    assert main([*argv, "--physics", "robosuite", "--json", str(out)]) == 0
    assert main([*argv, "--json", str(tmp_path / "lean.json")]) == 0
    episodes = {path.stem: json.loads(path.read_text())["episodes"] for path in (out, tmp_path / "lean.json")}
    assert [e["steps"] for e in episodes["robosuite"]] == [15, 15]
    for theirs, ours in zip(episodes["robosuite"], episodes["lean"], strict=True):
        assert _without_run_details(theirs.pop("outcome")) == _without_run_details(ours.pop("outcome"))
        assert theirs == ours
