"""`tune`: Optuna (TPE) over a program's PARAMS bounds; the offline default mutator.

One study per island, stored in the run directory. A child is its parent's code with new constants;
its score on the parent's seeds is told back to the study. This is also the honest "blind parameter
search" baseline the paper argues against. Samplers are seeded per trial from (run seed, island,
trial number), so a resumed run asks the same questions an uninterrupted one would.
"""

from __future__ import annotations

from pathlib import Path

import optuna
from optuna.distributions import FloatDistribution, IntDistribution
from optuna.trial import TrialState

from evo_aor.evolution.scoring import Score
from evo_aor.mutators.base import MutationContext, Proposal
from evo_aor.program import Program
from evo_aor.vocab import Kind

optuna.logging.set_verbosity(optuna.logging.WARNING)


class TuneMutator:
    name = "tune"
    concurrent = False  # a TPE ask takes milliseconds
    overlap = True
    kinds = (Kind.TUNE,)
    calls_per_proposal = 0

    def __init__(self, run_dir: Path, run_seed: int = 0, startup_trials: int = 6):
        self.storage = f"sqlite:///{Path(run_dir) / 'optuna.sqlite3'}"
        self.run_seed = run_seed
        self.startup_trials = startup_trials
        self._studies: dict[int, optuna.Study] = {}

    def study(self, island: int) -> optuna.Study:
        if island not in self._studies:
            study = optuna.create_study(
                study_name=f"island-{island}", storage=self.storage, direction="maximize", load_if_exists=True
            )
            # Trials asked before a crash were never told: close them so TPE does not wait on them.
            for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
                study.tell(trial.number, state=TrialState.FAIL)
            self._studies[island] = study
        return self._studies[island]

    def evidence_seeds(self, context: MutationContext) -> list[int]:
        return []  # a trial needs scores only

    def propose(self, context: MutationContext) -> Proposal:
        parent = Program(context.parent.source)
        if not parent.params:
            reason = "the parent has no PARAMS to tune"
            return Proposal(None, "tune", self.name, reason=reason, failure=reason)
        study = self.study(context.island)
        trial_count = len(study.get_trials(deepcopy=False))
        study.sampler = optuna.samplers.TPESampler(
            seed=(self.run_seed * 1_000_003 + context.island * 10_007 + trial_count) % 2**31,
            n_startup_trials=self.startup_trials,
        )
        distributions = {
            name: IntDistribution(int(low), int(high))
            if name in parent.integer_params
            else FloatDistribution(low, high)
            for name, (_, low, high) in parent.params.items()
            if low < high
        }
        trial = study.ask(fixed_distributions=distributions)
        child = parent.with_params(trial.params)
        changes = ", ".join(f"{k}={trial.params[k]:.4g}" for k in sorted(trial.params))
        return Proposal(
            source=child.source,
            kind="tune",
            mutator=self.name,
            strategy=parent.strategy,
            diagnosis=("parameters",),
            reason=f"trial {trial.number}: {changes}",
            token=(context.island, trial.number),
        )

    def feedback(self, proposal: Proposal, child: Score | None, parent: Score) -> None:
        if proposal.token is None:
            return
        island, number = proposal.token
        study = self.study(island)
        if child is None or child.n == 0:
            study.tell(number, state=TrialState.FAIL)
        else:
            study.tell(number, child.rate + 0.01 * child.mean_staged)
