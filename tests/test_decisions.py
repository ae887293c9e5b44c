"""The search's decisions on plain data, without robosuite: admission under noise, cascade stops,
selection of promising children, migration ring, restarts with a seed of another family, the tabu
list, and budgets with proposals in flight. Each test builds a population and islands by hand."""

from __future__ import annotations

import numpy as np
import pytest

from evo_aor.config import SearchConfig
from evo_aor.evolution import budget, pipeline, policy
from evo_aor.evolution.islands import Island, SamplingConfig, plan_migrations
from evo_aor.evolution.pipeline import Candidate
from evo_aor.evolution.population import Population, ProgramMeta
from evo_aor.evolution.scoring import SeedResult
from evo_aor.evolution.splits import SeedSplits
from evo_aor.evolution.views import Views
from evo_aor.mutators.base import ProposalBudget
from evo_aor.vocab import Event, Kind, Role, Split, Stage, Status

CONFIG = SearchConfig(task="lift", search_seeds=8, cascade_seeds=2, selection_seeds=8, held_out_seeds=4)


class NoStore:
    def outcome(self, *args):
        return None


def population(config: SearchConfig = CONFIG) -> Population:
    return Population(SeedSplits.for_config(config))


def add(
    pop: Population,
    program_id: int,
    *,
    island=0,
    parent=None,
    kind=Kind.REFLECT,
    family="a",
    strategy="s",
    origin=None,
    code=None,
):
    pop.add(
        ProgramMeta(
            id=program_id,
            island=island,
            parent_ids=[] if parent is None else [parent],
            origin=origin or program_id,
            code_hash=code or f"h{program_id}",
            strategy=strategy,
            family=family,
            kind=kind,
            status=Status.EVALUATED,
            migrant=kind == Kind.MIGRATION,
            length=100,
        )
    )


def results(pop: Population, program_id: int, split: str, successes: list[bool], steps: int = 100):
    seeds = pop.splits.of(split)
    for seed, ok in zip(seeds, successes, strict=False):
        pop.record(program_id, split, seed, SeedResult(ok, steps, 1.0 if ok else 0.3, None if ok else "grasp_miss"))


def test_a_lucky_few_seeds_never_displace_a_measured_best():
    pop = population()
    add(pop, 1, kind=Kind.FOUNDER)
    add(pop, 2, parent=1)
    results(pop, 1, Split.SEARCH, [True] * 7 + [False])  # 14/16 confirmed
    results(pop, 1, Split.SELECTION, [True] * 7 + [False])
    results(pop, 2, Split.SEARCH, [True, True, True])  # 3/3: a higher rate, a lower Wilson bound
    island = Island(0, members=[1], best=1)
    notes = policy.admit(island, 2, pop, single_lineage=False)
    assert island.best == 1 and Event.NEW_BEST not in [n.event for n in notes]
    results(pop, 2, Split.SEARCH, [True] * 8)
    results(pop, 2, Split.SELECTION, [True] * 8)  # 16/16 now
    notes = policy.admit(island, 2, pop, single_lineage=False)
    assert island.best == 2 and notes[0].event == Event.NEW_BEST and "replaces 1" in notes[0].message


def test_unconfirmed_evidence_makes_a_member_but_takes_nothing():
    pop = population()
    add(pop, 1, kind=Kind.FOUNDER)
    results(pop, 1, Split.SEARCH, [True] * 8)
    island = Island(0)
    assert policy.admit(island, 1, pop, single_lineage=False, confirmed=False) == []
    assert island.members == [1] and island.best is None and not island.archive


def test_the_cascade_stops_a_child_that_can_no_longer_reach_its_parent():
    pop = population()
    add(pop, 1, kind=Kind.FOUNDER)
    add(pop, 2, parent=1)
    results(pop, 1, Split.SEARCH, [True] * 8)  # the parent solved all 8
    island = Island(0, members=[1], best=1)
    child = Candidate(2, Role.CHILD, Stage.CASCADE)
    results(pop, 2, Split.SEARCH, [True, False])  # one of the two cascade seeds failed
    assert pipeline.after_stage(child, pop, island, CONFIG) == pipeline.CascadeStopped(target=8)
    pop2 = population()
    add(pop2, 1, kind=Kind.FOUNDER)
    add(pop2, 2, parent=1)
    results(pop2, 1, Split.SEARCH, [True] * 6 + [False] * 2)
    results(pop2, 2, Split.SEARCH, [True, False])  # 1 + 6 remaining >= 6: it may still tie
    assert pipeline.after_stage(child, pop2, island, CONFIG) == pipeline.NextStage(Stage.SEARCH)
    assert pipeline.stage_seeds(child, pop.splits, 2) == list(pop.splits.search[:2])
    child.stage = Stage.SEARCH
    assert pipeline.stage_seeds(child, pop.splits, 2) == list(pop.splits.search[2:])


def test_a_tie_on_the_search_seeds_goes_to_the_selection_seeds_a_loss_does_not():
    pop = population()
    for program_id in (1, 2, 3):
        add(
            pop,
            program_id,
            parent=None if program_id == 1 else 1,
            kind=Kind.FOUNDER if program_id == 1 else Kind.REFLECT,
        )
    results(pop, 1, Split.SEARCH, [True] * 7 + [False])
    results(pop, 2, Split.SEARCH, [True] * 7 + [False], steps=80)  # the same rate, faster
    results(pop, 3, Split.SEARCH, [True] * 6 + [False] * 2)  # worse
    island = Island(0, members=[1], best=1, archive={"a|grasp_miss": 1})
    assert pipeline.promising(2, pop, island, single_lineage=False)
    assert not pipeline.promising(3, pop, island, single_lineage=False)  # its cell is held by a better one
    decided = pipeline.after_stage(Candidate(3, Role.CHILD, Stage.SEARCH), pop, island, CONFIG)
    assert decided == pipeline.ChildDecided()


def test_migration_goes_round_the_ring_and_skips_migrants_and_held_code():
    pop = population()
    for island in range(3):
        add(pop, island + 1, island=island, kind=Kind.FOUNDER, code=f"c{island}")
    add(pop, 4, island=2, kind=Kind.MIGRATION, origin=1, code="c0")
    islands = [Island(0, members=[1], best=1), Island(1, members=[2], best=2), Island(2, members=[3, 4], best=4)]
    moves, skipped = plan_migrations(
        islands, lambda p: pop.meta[p].migrant, lambda t, p: pop.island_holds(islands[t], p)
    )
    # Each best goes to the next island; island 2's best is a migrant and never migrates again.
    assert [(m.source_island, m.target_island, m.program_id) for m in moves] == [(0, 1, 1), (1, 2, 2)]
    assert skipped == []
    islands[2].members.append(5)
    add(pop, 5, island=2, code="c1")
    moves, skipped = plan_migrations(
        islands, lambda p: pop.meta[p].migrant, lambda t, p: pop.island_holds(islands[t], p)
    )
    assert [(m.source_island, m.target_island) for m in skipped] == [(1, 2)]  # island 2 holds c1 now
    assert policy.due(5, 5, last=0) and not policy.due(5, 5, last=5) and not policy.due(0, 5, last=0)


def test_a_restart_reseeds_with_a_founder_of_a_family_the_island_does_not_hold():
    pop = population()
    for program_id, family in ((1, "centred"), (2, "yaw"), (3, "release")):
        add(pop, program_id, island=program_id - 1, kind=Kind.FOUNDER, family=family)
    islands = [Island(0, members=[1]), Island(1, members=[2]), Island(2, members=[3])]
    picks = {policy.reseed_founder(islands[0], islands, pop, np.random.default_rng(s)) for s in range(40)}
    assert picks == {2, 3}  # never its own family; the least held others, drawn at random
    islands[1].members.append(3)  # "release" is now held twice, "yaw" once
    picks = {policy.reseed_founder(islands[0], islands, pop, np.random.default_rng(s)) for s in range(40)}
    assert picks == {2}


def test_the_next_island_is_the_one_with_the_fewest_children_decided_or_in_flight():
    islands = [Island(0, generation=3), Island(1, generation=2), Island(2, generation=2)]
    assert policy.next_island(islands, busy=[]).index == 1
    assert policy.next_island(islands, busy=[1]).index == 2
    assert policy.next_island(islands, busy=[1, 2, 2]).index == 0


def test_kinds_follow_the_mutator_the_island_and_the_stagnation():
    islands = [Island(0, best=1), Island(1, best=2)]
    rng = np.random.default_rng(0)
    assert policy.choose_kind(islands[0], islands, (Kind.TUNE,), False, 6, False, rng) == Kind.TUNE
    llm = (Kind.REFLECT, Kind.CROSSOVER, Kind.EXPLORE)
    assert policy.choose_kind(islands[0], islands, llm, True, 6, False, rng) == Kind.EXPLORE
    islands[0].generation, islands[0].last_improvement = 3, 0
    assert policy.choose_kind(islands[0], islands, llm, False, 6, False, rng) == Kind.EXPLORE  # 3 >= 6 // 2
    assert policy.choose_kind(islands[0], islands, llm, False, 6, True, rng) == Kind.REFLECT  # the AOR loop
    islands[0].generation = 0
    kinds = [
        policy.choose_kind(islands[0], islands, llm, False, 6, False, np.random.default_rng(s)) for s in range(400)
    ]
    assert 0.08 < kinds.count(Kind.CROSSOVER) / 400 < 0.22  # about one in seven


def test_the_tabu_list_keeps_every_strategy_tried_after_a_restart_empties_its_island():
    pop = population()
    add(pop, 1, kind=Kind.FOUNDER, family="centred", strategy="centred place")
    add(pop, 2, parent=1, family="centred", strategy="lower hover")
    add(pop, 3, kind=Kind.RESEED, family="yaw", strategy="yaw place", origin=9)
    add(pop, 9, island=1, kind=Kind.FOUNDER, family="yaw", strategy="yaw place")
    for program_id in (1, 2, 9):
        results(pop, program_id, Split.SEARCH, [True] * 5 + [False] * 3)
    islands = [Island(0, members=[3], best=3), Island(1, members=[9], best=9)]  # island 0 was restarted
    tabu = Views(pop, NoStore(), "/nonexistent").tabu(islands)
    rows = {(t.island, t.strategy): t.alive for t in tabu}
    assert rows == {(0, "centred place"): False, (0, "lower hover"): False, (1, "yaw place"): True}
    assert all(t.score.n == 8 for t in tabu)


def test_lineage_memory_compares_a_cascade_stopped_child_on_the_seeds_it_ran():
    pop = population()
    add(pop, 1, kind=Kind.FOUNDER)
    add(pop, 2, parent=1)
    results(pop, 1, Split.SEARCH, [True] * 8)
    results(pop, 2, Split.SEARCH, [True, False])
    (entry,) = Views(pop, NoStore(), "/nonexistent").lineage(1)
    assert (entry.seeds_compared, entry.search_seeds, entry.score_change) == (2, 8, pytest.approx(-0.5))


def test_budget_shares_with_proposals_in_flight_never_add_up_past_the_limits():
    config = SearchConfig(task="lift", budget=50, max_llm_calls=7, max_cost_usd=1.0)
    spent = budget.Spent(proposals=2, episodes=10, llm_calls=3, cost_usd=0.4)
    first = budget.share(config, spent, calls_per_proposal=3, slots=2)
    assert (first.llm_calls, first.cost_usd) == (3, pytest.approx(0.3))  # 4 calls and $0.60 left, 2 slots
    held = budget.Spent(2, 10, 3, 0.4, held=(first,))
    second = budget.share(config, held, calls_per_proposal=3, slots=2)
    assert (second.llm_calls, second.cost_usd) == (1, pytest.approx(0.3))
    both = budget.Spent(2, 10, 3, 0.4, held=(first, second))
    assert budget.share(config, both, 3, 2).llm_calls == 0
    assert budget.exhausted(config, both, 3, 2) is None  # wait: those in flight may give some back
    assert budget.empty_share(config, both, 3, 2)  # ... and start nothing meanwhile
    assert not budget.empty_share(config, held, 3, 2)
    done = budget.Spent(2, 10, 7, 0.4)
    assert budget.exhausted(config, done, 3, 2) == "max-llm-calls 7 reached"
    assert budget.exhausted(config, budget.Spent(49, 0, 0, 0.0, held=(ProposalBudget(),)), 3, 2).startswith(
        "budget of 50"
    )
    assert budget.share(config, spent, calls_per_proposal=0, slots=2) == ProposalBudget()  # tune: no LLM budget


def test_choose_parent_is_the_best_in_the_aor_loop_and_a_draw_on_islands():
    pop = population()
    for program_id, ok in ((1, 7), (2, 5), (3, 2)):
        add(pop, program_id, kind=Kind.FOUNDER if program_id == 1 else Kind.REFLECT)
        results(pop, program_id, Split.SEARCH, [True] * ok + [False] * (8 - ok))
    island = Island(0, members=[1, 2, 3], best=2)
    sampling = SamplingConfig(temperature=0.1, archive_probability=0.0)
    assert policy.choose_parent(island, pop, sampling, np.random.default_rng(0), "single") == 2
    draws = [policy.choose_parent(island, pop, sampling, np.random.default_rng(s), "islands") for s in range(300)]
    assert draws.count(1) > draws.count(2) > draws.count(3)
    assert policy.choose_parent(Island(0, members=[1, 2, 3]), pop, sampling, np.random.default_rng(0), "islands") == 1
    assert policy.choose_parent(island, pop, sampling, np.random.default_rng(0), "independent") == 1  # the founder
