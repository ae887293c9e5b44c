"""A run's budgets with proposals in flight: what the next proposal may spend, and when none may
start again. Pure arithmetic over what was spent and what the proposals in flight hold."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from evo_aor.config import SearchConfig
from evo_aor.mutators.base import ProposalBudget


@dataclass(frozen=True)
class Spent:
    """What the run has used so far, and the shares its proposals in flight hold."""

    proposals: int  # recorded
    episodes: int  # search, selection and evidence episodes, running ones included
    llm_calls: int  # recorded
    cost_usd: float  # recorded
    held: Sequence[ProposalBudget] = ()  # one per proposal in flight


def share(config: SearchConfig, spent: Spent, calls_per_proposal: int, slots: int) -> ProposalBudget:
    """What the next proposal may spend: the run's limits less what was spent and what is held.
    Calls: at most one proposal's worth; cost: an equal share of what is left among the free slots."""
    if not calls_per_proposal:
        return ProposalBudget()
    calls = cost = None
    if config.max_llm_calls is not None:
        left = config.max_llm_calls - spent.llm_calls - sum(b.llm_calls or 0 for b in spent.held)
        calls = max(0, min(left, calls_per_proposal))
    if config.max_cost_usd is not None:
        left = config.max_cost_usd - spent.cost_usd - sum(b.cost_usd or 0.0 for b in spent.held)
        cost = max(0.0, left) / max(1, slots - len(spent.held))
    return ProposalBudget(llm_calls=calls, cost_usd=cost)


def exhausted(config: SearchConfig, spent: Spent, calls_per_proposal: int, slots: int) -> str | None:
    """Why no proposal may start now and none ever will again. None: one may start, or may once the
    proposals in flight are recorded and give back what they did not use."""
    if spent.proposals + len(spent.held) >= config.budget:
        return f"budget of {config.budget} candidates reached"
    if config.max_episodes is not None and spent.episodes >= config.max_episodes:
        return f"max-episodes {config.max_episodes} reached"
    next_share = share(config, spent, calls_per_proposal, slots)
    if _empty(next_share):
        if spent.held:
            return None  # wait: they may leave some of their share unused
        if next_share.llm_calls == 0:
            return f"max-llm-calls {config.max_llm_calls} reached"
        return f"max-cost-usd {config.max_cost_usd:g} reached"
    return None


def empty_share(config: SearchConfig, spent: Spent, calls_per_proposal: int, slots: int) -> bool:
    """Whether the next proposal would get nothing to spend: none may start now (a proposal that
    started anyway would be dropped for want of budget, which would end the run early)."""
    return _empty(share(config, spent, calls_per_proposal, slots))


def _empty(budget: ProposalBudget) -> bool:
    return budget.llm_calls == 0 or (budget.cost_usd is not None and budget.cost_usd <= 0)
