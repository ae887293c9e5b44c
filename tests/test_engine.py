"""The island engine's mechanisms, each on a real (small) Lift search with real workers."""

from __future__ import annotations

import numpy as np
import pytest
from engine_support import ScriptedMutator, blind_variant, grasp_variant, run_engine, small

from evo_aor.evolution.splits import SeedSplits


def programs_by_kind(run, kind):
    return run.programs[run.programs["mutation_kind"] == kind]


def test_a_duplicate_child_is_not_evaluated(tmp_path):
    # Same code as the parent up to comments and formatting: a duplicate.
    mutator = ScriptedMutator(lambda c: c.parent.source.replace("class Vision:", "# same code\nclass Vision:"))
    config = small(islands=1, budget=1, held_out_seeds=0)
    summary, run = run_engine(config, mutator, tmp_path / "run")
    child = run.programs[run.programs["mutation_kind"] == "reflect"].iloc[0]
    assert child["status"] == "duplicate"
    assert (run.evaluations["program_id"] == child["id"]).sum() == 0
    assert "duplicate" in set(run.events["kind"])
    assert summary.candidates == 1


@pytest.mark.slow
def test_the_live_view_counts_the_held_out_episodes_of_the_finals(tmp_path):
    config = small(islands=1, budget=1, held_out_seeds=3)
    mutator = ScriptedMutator(lambda c: grasp_variant(14))
    summary, _ = run_engine(config, mutator, tmp_path / "run", status_every_s=0.0)
    shown = [
        line.split("held-out: ")[1]
        for line in (tmp_path / "run" / "search.log").read_text().splitlines()
        if "held-out: " in line
    ]
    finals = len(summary.held_out)
    assert finals >= 1 and shown
    totals = {int(text.split()[0].split("/")[1]) for text in shown}
    assert totals == {finals * 3}
    done = [int(text.split("/")[0]) for text in shown]
    assert done == sorted(done) and done[0] < finals * 3


def test_the_cascade_stops_a_hopeless_child_early(tmp_path):
    # The grasp founder solves all 3 search seeds; a blind child cannot reach 3/3 after failing seed 1.
    mutator = ScriptedMutator(lambda c: blind_variant(9))
    config = small(islands=1, budget=1, held_out_seeds=0)
    summary, run = run_engine(config, mutator, tmp_path / "run")
    grasp_founder = run.programs[run.programs["family"] == "grasp"].iloc[0]
    child = programs_by_kind(run, "reflect").iloc[0]
    assert child["parent_ids"] == [int(grasp_founder["id"])]  # the better founder is the parent
    assert child["status"] == "stopped"
    evaluations = run.evaluations[run.evaluations["program_id"] == child["id"]]
    assert list(evaluations["seed"]) == [SeedSplits.for_config(config).search[0]]  # only the first seed
    assert summary.saved_by_cascade == 2
    assert "cascade_stop" in set(run.events["kind"])
    (child_score, parent_score) = mutator.feedbacks[0]
    assert child_score.n == 1 and parent_score.successes == 3


def test_parent_and_child_are_scored_on_the_same_seeds_and_a_better_child_becomes_best(tmp_path):
    # The blind founder's island gets the grasp program as a child: it must be re-evaluated on the
    # selection seeds and then replace the blind founder as the island's best.
    def script(context):
        return grasp_variant(16) if context.parent.family == "blind" else None

    config = small(islands=2, budget=2, held_out_seeds=0, migration_every=50)
    summary, run = run_engine(config, mutator=ScriptedMutator(script), out=tmp_path / "run")
    blind_founder = run.programs[(run.programs["family"] == "blind") & (run.programs["mutation_kind"] == "founder")]
    child = programs_by_kind(run, "reflect")
    child = child[child["parent_ids"].map(lambda p: p == [int(blind_founder.iloc[0]["id"])])].iloc[0]
    evaluations = run.evaluations
    search = evaluations[evaluations["split"] == "search"]
    child_seeds = set(search[search["program_id"] == child["id"]]["seed"])
    parent_seeds = set(search[search["program_id"] == blind_founder.iloc[0]["id"]]["seed"])
    assert child_seeds == parent_seeds == set(SeedSplits.for_config(config).search)
    assert ((evaluations["program_id"] == child["id"]) & (evaluations["split"] == "selection")).sum() == 1
    new_bests = run.events[(run.events["kind"] == "new_best") & (run.events["program_id"] == child["id"])]
    assert len(new_bests) == 1
    assert summary.islands[int(child["island"])]["best"] == int(child["id"])


def test_migration_copies_the_reevaluated_best_to_the_next_island_once(tmp_path):
    config = small(islands=2, budget=4, held_out_seeds=0, migration_every=1, stagnation_generations=50)
    mutator = ScriptedMutator(lambda c: None)  # dropped proposals still count as generations
    _, run = run_engine(config, mutator, tmp_path / "run")
    migrants = run.programs[run.programs["mutation_kind"] == "migration"]
    assert len(migrants) == 2  # first round: each island's best to the next; later rounds: skipped
    for _, migrant in migrants.iterrows():
        source = run.programs[run.programs["id"] == migrant["parent_ids"][0]].iloc[0]
        assert migrant["migrant"] == 1 and migrant["island"] == (source["island"] + 1) % 2
        assert migrant["code_hash"] == source["code_hash"]
        # The migrant was a confirmed best: it has selection evaluations (shared through its origin).
        origin = int(migrant["origin_id"])
        assert ((run.evaluations["program_id"] == origin) & (run.evaluations["split"] == "selection")).any()
    assert (run.evaluations["program_id"].isin(migrants["id"])).sum() == 0  # copies are not re-run
    assert "migration_skipped" in set(run.events["kind"])  # targets already hold the code


def test_a_stagnant_island_restarts_with_a_seed_of_another_family(tmp_path):
    config = small(islands=1, budget=2, held_out_seeds=0, stagnation_generations=2)
    # Hopeless children: the island never improves.
    mutator = ScriptedMutator(lambda c: blind_variant(10 + c.generation))
    summary, run = run_engine(config, mutator, tmp_path / "run")
    restarts = run.events[run.events["kind"] == "restart"]
    assert len(restarts) == 1
    reseed = programs_by_kind(run, "reseed").iloc[0]
    assert reseed["family"] == "blind"  # the island held grasp (its best); it is reseeded with the other
    assert summary.islands[0]["restarts"] == 1
    assert summary.islands[0]["best"] == int(reseed["id"])


def test_a_short_real_tune_search_on_lift(tmp_path):
    config = small(mutator="tune", budget=4, held_out_seeds=2, seed=3)
    from evo_aor.search import run as search

    summary = search(config, out=tmp_path / "run", quiet=True)
    from evo_aor.runs.results import load, program_scores

    run = load(tmp_path / "run")
    children = programs_by_kind(run, "tune")
    assert len(children) == 4 and summary.candidates == 4
    # A tune child is its parent's code with new PARAMS values.
    parent = run.programs[run.programs["id"] == children.iloc[0]["parent_ids"][0]].iloc[0]
    assert children.iloc[0]["family"] == parent["family"]
    assert (tmp_path / "run" / "optuna.sqlite3").is_file()
    assert (tmp_path / "run" / "config.toml").is_file() and (tmp_path / "run" / "search.log").is_file()
    assert summary.best_program is not None and summary.best_program in summary.held_out
    assert summary.held_out[summary.best_program].n == 2
    scores = program_scores(run)
    assert scores[scores["mutation_kind"] == "founder"]["n"].min() == 3
    assert 0.0 < summary.utilisation <= 1.0


def test_seed_splits_are_disjoint_and_reproducible():
    config = small(search_seeds=16, selection_seeds=16, held_out_seeds=100)
    splits = SeedSplits.for_config(config)
    assert splits == SeedSplits.for_config(config)
    assert len(set(splits.search) | set(splits.selection) | set(splits.held_out)) == 132
    assert np.all(np.array(splits.search) >= 0)
