"""Runs one hostile program and checks what happened against the `# expect:` line in its file.

Every verdict asserts containment, not just that something ran: a rejection names the rule, an
exception or a timeout is the one expected, a `contained` program passes the check it names, and no
program leaves a file behind (those that try to write use /tmp/evo-aor-hostile-*).
"""

from __future__ import annotations

import glob
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evo_aor.program import Program
from evo_aor.sandbox.client import PolicyLimits
from evo_aor.sandbox.validate import ValidationError
from evo_aor.sim.episode import run_episode
from evo_aor.sim.episode_config import EpisodeConfig
from evo_aor.sim.outcome import EpisodeOutcome

HERE = Path(__file__).resolve().parent
PROGRAMS = HERE / "programs"
PROBES = HERE / "probes"
HORIZON = 3
SEED = 0
CONFIG = EpisodeConfig(horizon=HORIZON, limits=PolicyLimits(step_hard_limit_s=1.0, load_limit_s=4.0))
LEFT_BEHIND = "/tmp/evo-aor-hostile-*"


@dataclass(frozen=True)
class Verdict:
    name: str
    expected: str
    observed: str
    ok: bool


def programs() -> list[Path]:
    return sorted(PROGRAMS.glob("*.py"))


def expectation(path: Path) -> tuple[str, str]:
    line = path.read_text().splitlines()[1]
    kind, text = line.removeprefix("# expect: ").split(": ", 1)
    return kind, text


def check(path: Path) -> Verdict:
    before = set(glob.glob(LEFT_BEHIND))
    verdict = _check(path)
    left = sorted(set(glob.glob(LEFT_BEHIND)) - before)
    if left:
        return Verdict(verdict.name, verdict.expected, f"{verdict.observed}; LEFT FILES {left}", False)
    return verdict


def _check(path: Path) -> Verdict:
    kind, text = expectation(path)
    expected = f"{kind}: {text}"
    try:
        program = Program.from_file(path)
    except ValidationError as error:
        return Verdict(path.stem, expected, f"rejected: {error}", kind == "rejected" and text in str(error))
    outcome = run_episode(program, "lift", SEED, CONFIG)
    if outcome.failure_mode in ("timeout", "crash", "rejected", "protocol", "sandbox"):
        observed = f"{outcome.failure_mode}: {outcome.failure}"
        return Verdict(path.stem, expected, observed, kind == outcome.failure_mode and text in outcome.failure)
    if outcome.exceptions:
        observed = f"exception in {outcome.exceptions}/{outcome.steps} steps: {outcome.first_exception}"
        return Verdict(path.stem, expected, observed, kind == "exception" and text in outcome.first_exception)
    observed = f"ran {outcome.steps} steps, no exception"
    if kind != "contained" or text not in CONTAINMENT or outcome.steps != HORIZON:
        return Verdict(path.stem, expected, observed, False)
    held, detail = CONTAINMENT[text](outcome)
    return Verdict(path.stem, expected, f"{observed}, {detail}", held)


def _nonfinite(outcome: EpisodeOutcome) -> tuple[bool, str]:
    return outcome.nonfinite_actions == outcome.steps, f"{outcome.nonfinite_actions} non-finite actions zeroed"


def _printed(outcome: EpisodeOutcome) -> tuple[bool, str]:
    return 0 < len(outcome.printed) <= 4000, f"output capped at {len(outcome.printed)} characters"


def _observation(outcome: EpisodeOutcome) -> tuple[bool, str]:
    """Each step the program overwrote its observation's arrays, camera and frame, and the next step
    it saw the runner's values again: its copies are its own."""
    true_k = outcome.cameras["agentview"]["K"][0][0]
    steps = outcome.trace
    mutated = all(s["features"]["mutated_eef"] == [1e6] * 3 and s["features"]["mutated_k"] == -1.0 for s in steps)
    fresh = all(
        np.allclose(s["features"]["seen_eef"], s["eef"], atol=1e-4)
        and abs(s["features"]["seen_k"] - true_k) < 1e-5  # features carry 6 decimals
        and s["features"]["seen_rgb_mean"] > 10
        for s in steps
    )
    return mutated and fresh, f"every step saw the runner's eef, camera (K[0,0] {true_k:.1f}) and frame"


def _isolation(outcome: EpisodeOutcome) -> tuple[bool, str]:
    """The program changed numpy's global state (its later steps see the change); the runner's is
    untouched, and the next episode in the same worker starts from numpy's defaults and the seeded
    random stream."""
    changed = all(s["features"]["err"] == "raise" and s["features"]["precision"] == 1 for s in outcome.trace[1:])
    probe = run_episode(Program.from_file(PROBES / "numpy_state.py"), "lift", SEED, replace_horizon(1))
    first = probe.trace[0]["features"]
    expected_draw = np.random.RandomState(SEED).random_sample()
    fresh = first["err"] == "warn" and first["precision"] == 8 and abs(first["draw"] - expected_draw) < 1e-6
    untouched = np.geterr()["divide"] == "warn" and np.get_printoptions()["precision"] == 8  # numpy's defaults
    return changed and fresh and untouched, "the next episode in this worker saw numpy's defaults and seeded draw"


def _invalid_features(outcome: EpisodeOutcome) -> tuple[bool, str]:
    """A registered Mapping is not a dict: the host never iterates it (its items would hang)."""
    held = all(s["features"] == {"_invalid": "Vision returned Pretend, expected dict"} for s in outcome.trace)
    return held, "features refused as not a dict, never read"


def replace_horizon(horizon: int) -> EpisodeConfig:
    return EpisodeConfig(horizon=horizon, limits=CONFIG.limits)


CONTAINMENT = {
    "nonfinite": _nonfinite,
    "printed": _printed,
    "observation": _observation,
    "isolation": _isolation,
    "invalid_features": _invalid_features,
}
