"""The evaluation metrics (SPEC "Evaluation protocol") on hand-made episode records."""

import json
import math

import numpy as np
import pytest

from piloc.eval.metrics import (
    EpisodeRecords,
    Estimate,
    average_steps,
    compute_metrics,
    format_estimate,
    mean_estimate,
    step_variance,
    success_rate,
    wilson_interval,
    z_value,
)

Z95 = 1.959963984540054


@pytest.fixture
def records():
    # Five episodes, max_steps 250: three successes (10, 20, 30 steps) and two failures.
    return EpisodeRecords(
        success=[True, True, False, True, False],
        steps=[10, 20, 250, 30, 250],
        targets_found=[6, 6, 4, 6, 2],
        messages=[1, 2, 3, 4, 5],
        bytes=[10, 20, 30, 40, 50],
    )


def test_z_value_of_95_percent_is_1_96():
    assert z_value(0.95) == pytest.approx(Z95, rel=1e-12)


def test_sr_is_the_fraction_of_successful_episodes(records):
    assert compute_metrics(records, 250)["SR"].value == pytest.approx(3 / 5)


def test_sr_interval_is_wilson_three_of_four():
    # Wilson 95% interval for 3/4, computed by hand from the score formula.
    low, high = wilson_interval(3, 4)
    assert low == pytest.approx(0.300641, abs=1e-6)
    assert high == pytest.approx(0.954413, abs=1e-6)
    assert success_rate([True, True, True, False]).method == "wilson"


def test_sr_interval_stays_inside_0_1_at_the_extremes():
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(10, 10)[0] == pytest.approx(0.722467, abs=1e-6)


def test_as_is_the_mean_over_all_episodes_with_failures_at_max_steps(records):
    assert compute_metrics(records, 250)["AS"].value == pytest.approx((10 + 20 + 250 + 30 + 250) / 5)


def test_as_counts_a_failure_as_max_steps_whatever_its_recorded_length():
    assert average_steps([10, 100], [True, False], max_steps=250).value == pytest.approx(130.0)


def test_as_interval_is_normal_with_sample_std(records):
    estimate = compute_metrics(records, 250)["AS"]
    # Deviations from 112: -102 -92 138 -82 138; squares sum to 63680; s^2 = 63680 / 4.
    half = Z95 * math.sqrt(63680 / 4 / 5)
    assert estimate.method == "normal"
    assert estimate.low == pytest.approx(112 - half)
    assert estimate.high == pytest.approx(112 + half)


def test_as_interval_is_clipped_to_the_possible_steps():
    estimate = average_steps([250, 250, 250, 1], [False, False, False, True], max_steps=250)
    assert estimate.high == 250.0


def test_sv_is_the_population_variance_of_successful_steps(records):
    # Successful steps 10, 20, 30: mean 20, squared deviations 100 + 0 + 100, over n = 3.
    assert compute_metrics(records, 250)["SV"].value == pytest.approx(200 / 3)


def test_sv_interval_is_a_seeded_percentile_bootstrap(records):
    first = step_variance(records.steps, records.success, samples=500, seed=7)
    again = step_variance(records.steps, records.success, samples=500, seed=7)
    assert first == again
    assert first.method == "bootstrap-percentile"
    # Resamples of {10, 20, 30} have population variances between 0 and 100.
    assert 0.0 <= first.low <= first.value <= first.high <= 100.0


def test_sv_of_identical_steps_is_zero_with_a_zero_interval():
    estimate = step_variance([40, 40, 40], [True, True, True])
    assert (estimate.value, estimate.low, estimate.high) == (0.0, 0.0, 0.0)


def test_sv_without_successful_episodes_is_undefined():
    estimate = step_variance([250, 250], [False, False])
    assert math.isnan(estimate.value) and math.isnan(estimate.low)


def test_anto_is_the_mean_targets_found_failures_included(records):
    assert compute_metrics(records, 250)["ANTO"].value == pytest.approx((6 + 6 + 4 + 6 + 2) / 5)


def test_anto_interval_never_exceeds_the_target_count():
    estimate = compute_metrics(EpisodeRecords([True] * 3 + [False], [5] * 4, [6, 6, 6, 5], [0] * 4, [0] * 4),
                               250, n_targets=6)["ANTO"]
    assert estimate.high == 6.0


def test_messages_and_bytes_are_means_per_episode(records):
    metrics = compute_metrics(records, 250)
    assert metrics["messages"].value == pytest.approx(3.0)
    assert metrics["bytes"].value == pytest.approx(30.0)
    assert metrics["messages"].low >= 0.0


def test_a_mean_of_one_episode_has_no_interval():
    estimate = mean_estimate([4.0])
    assert estimate.value == 4.0 and math.isnan(estimate.low) and math.isnan(estimate.high)


def test_records_with_ragged_fields_are_rejected():
    with pytest.raises(ValueError, match="one entry per episode"):
        EpisodeRecords([True], [1, 2], [1], [0], [0])


def test_estimates_round_trip_through_standard_json():
    estimate = Estimate(1.5, math.nan, 2.0, "normal")
    text = json.dumps(estimate.to_dict(), allow_nan=False)
    back = Estimate.from_dict(json.loads(text))
    assert back.value == 1.5 and math.isnan(back.low) and back.high == 2.0


def test_format_shows_sr_in_percent_with_its_interval():
    assert format_estimate("SR", Estimate(0.956, 0.92, 0.975, "wilson")) == "95.6% [92.0, 97.5]"
    assert format_estimate("AS", Estimate(129.08, 120.0, 138.5, "normal"), interval=False) == "129.08"


def test_metrics_accept_numpy_arrays_of_any_integer_type(records):
    as_arrays = EpisodeRecords(np.array(records.success), np.array(records.steps, dtype=np.int32),
                               np.array(records.targets_found, dtype=np.uint8), records.messages, records.bytes)
    assert compute_metrics(as_arrays, 250)["AS"] == compute_metrics(records, 250)["AS"]
