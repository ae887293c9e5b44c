"""An ablation directory made by `python -m evo_aor.ablate`: one run directory per arm and repeat,
read into per-run rows, per-arm tables and curves."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from evo_aor.analysis.tables import (
    ABLATION_MANIFEST,
    ARM_RUN_DIR,
    ARM_RUN_DONE,
    best_program,
    candidate_times,
    founder_of,
    held_out,
    run_best_history,
    scores,
)
from evo_aor.evolution.scoring import Score
from evo_aor.evolution.stats import wilson_interval
from evo_aor.paths import existing_path
from evo_aor.runs.results import Run, load
from evo_aor.runs.rundir import DATABASE_FILE

# == ablations ====================================================================================


@dataclass(frozen=True)
class ArmRun:
    """One arm-repeat of an ablation: its run (None until it has a database) and whether it finished."""

    arm: str
    repeat: int
    path: Path
    run: Run | None
    finished: bool


@dataclass(frozen=True)
class Ablation:
    """An ablation directory: its manifest and its arm-repeat runs, per arm in repeat order."""

    path: Path
    manifest: dict
    arms: dict[str, list[ArmRun]]

    @property
    def target(self) -> float:
        return float(self.manifest.get("target", 0.8))


def load_ablation(path: str | Path) -> Ablation:
    path = existing_path(path)
    manifest_file = path / ABLATION_MANIFEST
    if not manifest_file.is_file():
        raise FileNotFoundError(f"{path} is not an evo-aor ablation (no {ABLATION_MANIFEST})")
    manifest = tomllib.loads(manifest_file.read_text())
    order = manifest.get("arms", [])
    arms: dict[str, list[ArmRun]] = {}
    for child in sorted(path.iterdir()):
        match = ARM_RUN_DIR.match(child.name)
        if match is None or not child.is_dir():
            continue
        run = load(child) if (child / DATABASE_FILE).is_file() else None
        arm_run = ArmRun(match["arm"], int(match["repeat"]), child, run, (child / ARM_RUN_DONE).is_file())
        arms.setdefault(match["arm"], []).append(arm_run)
    ranked = sorted(arms, key=lambda arm: (order.index(arm) if arm in order else len(order), arm))
    return Ablation(path, manifest, {arm: sorted(arms[arm], key=lambda r: r.repeat) for arm in ranked})


def candidates_to(run: Run, target: float) -> float:
    """Candidates spent when the run's best first reached `target` success (confirmed); inf if never."""
    history = run_best_history(run)
    reached = history[history["rate"] >= target - 1e-12]
    return float(reached["candidates"].iloc[0]) if len(reached) else math.inf


def calls_to_selection(run: Run, target: float = 0.95) -> float:
    """LLM calls made (repair rounds included) when the run's best first reached `target` on its
    selection seeds; inf if it never did."""
    selection = scores(run, ["selection"])
    for row in run_best_history(run).itertuples():
        score = selection[int(row.program_id)]
        if score.n and score.rate >= target - 1e-12:
            return float((run.calls["created"] <= row.time).sum())
    return math.inf


def founder_failure_gone(run: Run) -> bool | None:
    """Does the run's best no longer show, on the held-out seeds, the dominant failure its founder
    shows there? None when either was not scored there or the founder never failed."""
    best = best_program(run)
    if best is None:
        return None
    held = run.evaluations[run.evaluations["split"] == "held_out"]
    origin = dict(zip(run.programs["id"], run.programs["score_id"], strict=True))
    founder_failures = held[(held["program_id"] == origin[founder_of(run, best)]) & ~held["success"]]
    best_episodes = held[held["program_id"] == origin[best]]
    if founder_failures.empty or best_episodes.empty:
        return None
    dominant = founder_failures["failure_mode"].value_counts().idxmax()
    return not (best_episodes["failure_mode"] == dominant).any()


def tokens_per_call(run: Run) -> float:
    """Mean input tokens per LLM call: as the API reported them, else as estimated from the prompt."""
    calls = run.calls
    if calls.empty:
        return math.nan
    reported = calls["input_tokens"] + calls["cache_read_tokens"] + calls["cache_write_tokens"]
    if (reported > 0).all():
        return float(reported.mean())
    if "text_tokens_estimate" in calls and calls["text_tokens_estimate"].notna().all():
        return float((calls["text_tokens_estimate"] + calls["image_tokens_estimate"]).mean())
    return math.nan


def best_curve(run: Run, grid: Iterable[int]) -> pd.DataFrame:
    """The run's best confirmed success (and Wilson interval) after each number of candidates."""
    history = run_best_history(run)
    grid = np.asarray(list(grid))
    index = np.searchsorted(history["candidates"].to_numpy(), grid, side="right") - 1
    frame = pd.DataFrame({"candidates": grid})
    for column in ("rate", "low", "high"):
        values = np.append(history[column].to_numpy(float), np.nan)  # index -1: nothing scored yet
        frame[column] = values[index]
    return frame


def mean_interval(values: Iterable[float]) -> tuple[float, float, float]:
    """Mean and Student-t 95% interval of the mean (clipped to [0, 1]); NaN bounds for one value."""
    from scipy import stats

    values = np.asarray([v for v in values if not np.isnan(v)], dtype=float)
    if len(values) == 0:
        return np.nan, np.nan, np.nan
    mean = float(values.mean())
    if len(values) < 2:
        return mean, np.nan, np.nan
    half = float(stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values)))
    return mean, max(0.0, mean - half), min(1.0, mean + half)


def _finished_runs(ablation: Ablation, arm: str) -> list[Run]:
    return [r.run for r in ablation.arms[arm] if r.finished and r.run is not None]


def ablation_runs(ablation: Ablation) -> pd.DataFrame:
    """One row per finished arm-repeat: its seed, best program, held-out score, candidates to target."""
    rows = []
    for arm, arm_runs in ablation.arms.items():
        for arm_run in arm_runs:
            if not arm_run.finished or arm_run.run is None:
                continue
            run = arm_run.run
            best = best_program(run)
            score = held_out(run, best) if best is not None else Score(0, 0, 0.0, 0.0)
            rows.append(
                {
                    "arm": arm,
                    "repeat": arm_run.repeat,
                    "seed": run.config.get("seed"),
                    "best": best,
                    "held_out_successes": score.successes,
                    "held_out_n": score.n,
                    "held_out": score.rate if score.n else np.nan,
                    "candidates_to_target": candidates_to(run, ablation.target),
                    "llm_calls": len(run.calls),
                    "calls_to_selection_95": calls_to_selection(run),
                    "founder_failure_gone": founder_failure_gone(run),
                    "tokens_per_call": tokens_per_call(run),
                }
            )
    columns = ["arm", "repeat", "seed", "best", "held_out_successes", "held_out_n", "held_out"]
    columns += ["candidates_to_target", "llm_calls", "calls_to_selection_95", "founder_failure_gone", "tokens_per_call"]
    return pd.DataFrame(rows, columns=columns)


def ablation_table(ablation: Ablation) -> pd.DataFrame:
    """Per arm: finished runs, mean final held-out success of the best with a Student-t 95% interval
    over repeats, the pooled held-out episodes with their Wilson interval, and the median number of
    candidates to reach the target (inf: not reached by half the runs)."""
    per_run = ablation_runs(ablation)
    rows = []
    for arm in ablation.arms:
        runs = per_run[per_run["arm"] == arm]
        mean, low, high = mean_interval(runs["held_out"])
        successes, n = int(runs["held_out_successes"].sum()), int(runs["held_out_n"].sum())
        pooled_low, pooled_high = wilson_interval(successes, n) if n else (np.nan, np.nan)
        to_target = runs["candidates_to_target"].to_numpy(float)
        to_95 = runs["calls_to_selection_95"].to_numpy(float)
        gone = [g for g in runs["founder_failure_gone"] if g is not None and not pd.isna(g)]
        rows.append(
            {
                "arm": arm,
                "runs": len(runs),
                "held_out_mean": mean,
                "low": low,
                "high": high,
                "pooled": f"{successes}/{n}",
                "pooled_low": pooled_low,
                "pooled_high": pooled_high,
                "median_candidates_to_target": float(np.median(to_target)) if len(to_target) else np.nan,
                "reached": f"{int(np.isfinite(to_target).sum())}/{len(to_target)}",
                "llm_calls": int(runs["llm_calls"].sum()),
                "median_calls_to_selection_95": float(np.median(to_95)) if len(to_95) else np.nan,
                "reached_selection_95": f"{int(np.isfinite(to_95).sum())}/{len(to_95)}",
                "founder_failure_gone": f"{sum(gone)}/{len(gone)}",
                "tokens_per_call": float(runs["tokens_per_call"].mean()) if len(runs) else np.nan,
            }
        )
    return pd.DataFrame(rows)


def ablation_curves(ablation: Ablation) -> pd.DataFrame:
    """Per arm and number of candidates: the mean best confirmed success over repeats and its 95%
    interval (Student-t over repeats; the Wilson interval when there is one repeat). The candidates
    run to the most any finished run proposed: a run stopped by its LLM calls or episodes proposes
    fewer than its candidate budget."""
    finished = {arm: _finished_runs(ablation, arm) for arm in ablation.arms}
    proposed = [len(candidate_times(run)) for runs in finished.values() for run in runs]
    horizon = max(proposed, default=0)
    rows = []
    for arm, runs in finished.items():
        curves = [best_curve(run, range(horizon + 1)) for run in runs]
        for c in range(horizon + 1):
            values = [curve["rate"].iloc[c] for curve in curves]
            mean, low, high = mean_interval(values)
            if len(curves) == 1:
                low, high = curves[0]["low"].iloc[c], curves[0]["high"].iloc[c]
            rows.append({"arm": arm, "candidates": c, "mean": mean, "low": low, "high": high, "runs": len(curves)})
    return pd.DataFrame(rows, columns=["arm", "candidates", "mean", "low", "high", "runs"])
