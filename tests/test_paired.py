"""Paired differences between methods (piloc.eval.paired) and ``piloc experiment paired``."""

import math

import pytest

from piloc.eval.paired import paired_difference, sign_test
from piloc.eval.runner import EvalResult

SETTINGS = {"split": "test", "n_agents": 2, "n_targets": 6, "max_steps": 250, "confidence": 0.95, "seed": 0}


def result(success, steps, env_seeds=None, **settings):
    """An EvalResult holding only what pairing reads: one episode per scenario, maps 0..n-1."""
    n = len(success)
    episodes = {"map_id": list(range(n)), "map_name": [f"map{i}" for i in range(n)],
                "env_seed": list(env_seeds or range(100, 100 + n)), "success": list(success), "steps": list(steps)}
    return EvalResult("piloc", "p", dict(SETTINGS, **settings), {}, episodes, {}, 0.0)


def binomial_tail(k: int, n: int) -> float:
    return sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n


@pytest.mark.parametrize("won, lost", [(0, 0), (5, 0), (3, 3), (7, 2), (1, 12), (40, 61)])
def test_the_sign_test_is_the_exact_binomial_tail_doubled(won, lost):
    n = won + lost
    expected = 1.0 if n == 0 else min(1.0, 2 * binomial_tail(min(won, lost), n))
    assert sign_test(won, lost) == pytest.approx(expected, rel=1e-12)
    assert sign_test(lost, won) == sign_test(won, lost)


def test_the_sign_test_stays_finite_for_thousands_of_pairs():
    assert 0.0 < sign_test(1400, 1600) < 0.001 and sign_test(1500, 1500) == 1.0


def test_one_file_against_one_counts_disagreeing_scenarios_and_uses_mcnemar():
    method = result([1, 1, 1, 0, 1, 1], [50, 60, 70, 250, 90, 100])
    reference = result([0, 0, 1, 1, 1, 1], [250, 250, 80, 90, 90, 100])
    difference = paired_difference([method], [reference])
    assert difference.scenarios == 6
    assert (difference.won, difference.lost) == (2, 1)
    assert difference.sr.value == pytest.approx(1 / 6)
    assert difference.test == "mcnemar-exact" and difference.p_value == pytest.approx(sign_test(2, 1))
    # Steps: -200, -190, -10, +160, 0, 0 -> mean -40.
    assert difference.steps.value == pytest.approx(-40.0)


def test_a_failure_counts_as_the_step_limit_whatever_steps_it_recorded():
    method = result([0], [30])
    reference = result([1], [40])
    assert paired_difference([method], [reference]).steps.value == pytest.approx(250 - 40)


def test_several_training_seeds_average_per_scenario_and_use_the_normal_test():
    seeds = [result([1, 1, 0, 1], [10] * 4), result([1, 0, 0, 1], [10] * 4), result([1, 1, 0, 1], [10] * 4)]
    reference = result([0, 1, 1, 1], [10] * 4)
    difference = paired_difference(seeds, [reference])
    # Per scenario d_s = +1, -1/3, -1, 0: the mean, -1/12, is the pooled SR (8 of 12) minus the reference's (3 of 4).
    assert difference.sr.value == pytest.approx(8 / 12 - 3 / 4)
    assert difference.won == pytest.approx(1.0) and difference.lost == pytest.approx(1 / 3 + 1)
    assert difference.sr.value == pytest.approx((difference.won - difference.lost) / 4)
    assert difference.test == "normal"
    assert difference.sr.low < difference.sr.value < difference.sr.high
    # The normal test's p agrees with its interval: the interval holds 0, so p > 0.05.
    assert difference.sr.low < 0.0 < difference.sr.high and difference.p_value > 0.05


def test_only_the_same_scenarios_are_paired():
    method = result([1, 1, 1], [10, 10, 10], env_seeds=[1, 2, 3])
    reference = result([0, 0, 0], [250] * 3, env_seeds=[1, 2, 99])
    assert paired_difference([method], [reference]).scenarios == 2
    with pytest.raises(ValueError, match="no scenario in common"):
        paired_difference([method], [result([0, 0, 0], [250] * 3, env_seeds=[1, 2, 3], n_agents=3)])


def test_identical_methods_differ_by_nothing():
    same = result([1, 0, 1, 1], [20, 250, 30, 40])
    difference = paired_difference([same], [same])
    assert difference.sr.value == 0.0 and difference.steps.value == 0.0
    assert (difference.won, difference.lost, difference.p_value) == (0, 0, 1.0)


def test_the_comparison_and_the_paired_command_agree_across_results_folders(tmp_path):
    """Two comparisons on other eval seeds, pooled by ``piloc experiment paired``; the same folder twice is refused."""
    import json

    from test_experiments import TINY, piloc

    from piloc.studies.paired import paired_table, read_runs

    first, second = tmp_path / "a", tmp_path / "b"
    assert piloc("comparison", *TINY, "--no-shipped", "--backend", "serial", "--out", str(first)) == 0
    assert piloc("comparison", *TINY, "--no-shipped", "--backend", "serial", "--first-seed", "1",
                 "--out", str(second)) == 0
    text = (first / "results.md").read_text()
    assert "## Paired against Frontier" in text and "| random |" in text.split("## Paired against Frontier")[1]
    rows = {row["labels"]["method"]: row for row in json.loads((first / "results.json").read_text())["rows"]}
    random_row = rows["random"]
    # One episode a scenario on both sides: the paired SR difference is the difference of the two SRs.
    assert random_row["paired"]["SR"]["value"] == pytest.approx(
        random_row["metrics"]["SR"]["value"] - rows["Frontier"]["metrics"]["SR"]["value"])
    assert random_row["paired"]["reference"] == "Frontier" and rows["Frontier"]["paired"] is None

    # The command on the comparison's own folder gives the comparison's own numbers.
    alone, copies = read_runs([first])
    assert copies == 0
    from piloc.eval.paired import paired_difference

    again = paired_difference(alone["random"], alone["Frontier"])
    recorded = random_row["paired"]
    assert again.sr.value == pytest.approx(recorded["SR"]["value"])
    assert again.steps.value == pytest.approx(recorded["AS"]["value"])
    assert (again.won, again.lost, again.test) == (recorded["won"], recorded["lost"], recorded["test"])

    pooled, copies = read_runs([first, second])
    assert copies == 0 and sorted(result.eval["seed"] for result in pooled["Frontier"]) == [0, 1]
    table = paired_table(pooled, "Frontier")
    assert "| random | 2 | 6 |" in table and "| Frontier |" not in table
    assert piloc("paired", str(first), str(second), "--out", str(tmp_path / "paired.md")) == 0
    assert (tmp_path / "paired.md").read_text().count("| random |") == 1
    # The same folder twice: every evaluation is an exact copy, counted once.
    twice, copies = read_runs([first, first])
    assert copies == sum(len(results) for results in alone.values())
    assert {label: len(results) for label, results in twice.items()} == \
        {label: len(results) for label, results in alone.items()}
    (first / "runs" / "broken").mkdir()
    (first / "runs" / "broken" / "results.json").write_text("{}")
    with pytest.raises(ValueError, match="broken/results.json is not an evaluation"):
        read_runs([first])
    with pytest.raises(ValueError, match="no row 'PILOC'"):
        paired_table(pooled, "PILOC")
    with pytest.raises(FileNotFoundError, match="holds no runs"):
        read_runs([tmp_path])


def test_the_comparison_refuses_a_paired_row_it_does_not_have(tmp_path):
    from test_experiments import TINY, piloc

    with pytest.raises(ValueError, match="--paired-against 'Frontir' is not a row"):
        piloc("comparison", *TINY, "--no-shipped", "--paired-against", "Frontir", "--out", str(tmp_path))


def test_the_ablation_pairs_each_trained_variant_with_the_full_model_and_the_paired_command_reads_it(tmp_path):
    import json

    from test_experiments import TINY, piloc

    from piloc.studies.common import POLICY_DIR
    from piloc.studies.paired import paired_table, read_runs

    full, without_pheromone = str(POLICY_DIR / "piloc-ablation.pt"), str(POLICY_DIR / "piloc-com.pt")
    out = tmp_path / "ablation"
    # The full model with two training seeds (the same file twice), one other variant.
    assert piloc("ablation", *TINY, "--backend", "serial", "--checkpoint-dir", str(tmp_path),
                 "--checkpoint", f"piloc={full}", "--checkpoint", f"piloc={full}",
                 "--checkpoint", f"piloc-com={without_pheromone}", "--out", str(out)) == 0
    section = (out / "results.md").read_text().split("## Paired against the full model `piloc`")[1].split("## Notes")[0]
    assert "| `piloc-com` |" in section and "piloc-ph" not in section, "untrained variants have no paired row"
    rows = {row["variant"]: row for row in json.loads((out / "results.json").read_text())["rows"]}
    assert rows["piloc-com"]["paired_against_full"]["scenarios"] == 3
    assert rows["piloc-ph"]["paired_against_full"] is None and rows["piloc"]["paired_against_full"] is None
    pooled, copies = read_runs([out])
    # The same file twice under the full model plays the very same episodes: one exact copy, counted once.
    assert copies == 1 and len(pooled["piloc learned"]) == 1
    assert "| piloc-com learned | 1 | 3 |" in paired_table(pooled, "piloc learned")


def test_a_row_without_shared_scenarios_gets_a_dash_not_an_error():
    from types import SimpleNamespace

    from piloc.studies.comparison import paired_rows

    # paired_rows reads each row's evaluations (a Summary's runs) and nothing else.
    frontier = SimpleNamespace(runs=[result([1, 0], [40, 250])])
    elsewhere = SimpleNamespace(runs=[result([1, 1], [30, 30], n_agents=3)])
    same = SimpleNamespace(runs=[result([1, 1], [30, 30])])
    summaries = {"Frontier": frontier, "other": elsewhere, "same": same}
    rows, data = paired_rows(summaries, ["Frontier", "other", "same"], "Frontier")
    assert rows[0][:2] == ["other", "0 (other scenarios)"] and "other" not in data
    assert rows[1][0] == "same" and data["same"]["won"] == 1


def test_the_normal_test_does_not_claim_certainty_without_spread():
    from piloc.eval.paired import normal_test

    # Two scenarios, each +1/3 (computed two ways, 1e-17 apart): no spread, so the sign test decides.
    differences = [1 / 3 - 0.0, 1.0 - 2 / 3]
    assert normal_test(differences) == pytest.approx(sign_test(2, 0)) == pytest.approx(0.5)
    assert normal_test([0.0, 0.0, 0.0]) == 1.0
    assert normal_test([1 / 3, -1 / 3, 0.0]) == pytest.approx(1.0)
    assert normal_test([1.0, 1 / 3, 2 / 3, 1.0, 1 / 3] * 20) < 0.001


def test_a_paired_command_row_without_shared_scenarios_gets_dashes():
    from piloc.studies.paired import paired_table

    rows = {"Frontier": [result([1, 0], [40, 250])], "bigger team": [result([1, 1], [30, 30], n_agents=3)]}
    assert "| bigger team | 1 | 0 (other scenarios) | — |" in paired_table(rows, "Frontier")


def test_other_map_pools_do_not_pair():
    method = result([1, 1], [30, 30])
    other_pool = result([0, 0], [250, 250])
    other_pool.episodes["map_name"] = ["elsewhere0", "elsewhere1"]
    with pytest.raises(ValueError, match="no scenario in common"):
        paired_difference([method], [other_pool])
