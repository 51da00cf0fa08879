"""Tests of the outcome classifier, completion ratio, Wilson intervals and the outcome table."""
from __future__ import annotations

import json

import pytest

from vitac.runtime.errors import InputError
from vitac.runtime.evaluation.outcome import (OUTCOMES, Outcome, TrialResult, classify_outcome, completion_ratio,
                                   evaluate_trial, format_outcome_table, outcome_table, wilson_interval)

L = 0.8  # object length [m]


def test_success_when_holding_within_final_five_percent():
    """A gripper holding the object with the final contact past 0.95 L is a success."""
    assert classify_outcome(0.79, 0.79, L, True, False, None) is Outcome.SUCCESS


def test_boundary_exactly_at_95_percent_is_success():
    """The final-5 % boundary is inclusive: a final contact at exactly 0.95 L succeeds."""
    assert classify_outcome(0.95 * L, 0.95 * L, L, True, False, None) is Outcome.SUCCESS
    assert classify_outcome(0.95 * L - 1e-6, 0.95 * L - 1e-6, L, True, False, None) is Outcome.EARLY_STOPPING


def test_early_stopping_when_holding_short_of_the_end():
    """Holding but stopped before the final 5 % is early stopping."""
    assert classify_outcome(0.5, 0.5, L, True, False, None) is Outcome.EARLY_STOPPING


def test_slid_back_out_of_the_final_five_percent_is_early_stopping():
    """Reaching the end then ending outside the final 5 % while holding is early stopping."""
    assert classify_outcome(0.79, 0.70, L, True, False, None) is Outcome.EARLY_STOPPING


def test_over_tracing_when_grasp_lost_after_reaching_the_end():
    """Losing the grasp after reaching the final 5 % is over-tracing."""
    assert classify_outcome(0.79, 0.80, L, False, False, 0.80) is Outcome.OVER_TRACING
    assert classify_outcome(0.95 * L, 0.95 * L, L, False, False, 0.95 * L) is Outcome.OVER_TRACING


def test_object_dropping_when_grasp_lost_before_the_end():
    """Losing the grasp before the final 5 % is object dropping."""
    assert classify_outcome(0.3, 0.3, L, False, False, 0.3) is Outcome.OBJECT_DROPPING
    assert classify_outcome(0.95 * L - 1e-6, 0.7, L, False, False, 0.7) is Outcome.OBJECT_DROPPING


def test_lost_without_a_loss_position_uses_the_final_arc():
    """``holding_at_end`` false with no loss position classifies from the arcs reached."""
    assert classify_outcome(0.2, 0.2, L, False, False, None) is Outcome.OBJECT_DROPPING
    assert classify_outcome(0.79, 0.79, L, False, False, None) is Outcome.OVER_TRACING


def test_collision_takes_precedence_over_everything():
    """A collision is a robot collision even if the trial otherwise succeeded or dropped."""
    assert classify_outcome(0.79, 0.79, L, True, True, None) is Outcome.ROBOT_COLLISION
    assert classify_outcome(0.3, 0.3, L, False, True, 0.3) is Outcome.ROBOT_COLLISION


def test_final_fraction_is_configurable():
    """A 10 % terminal fraction moves the boundary to 0.9 L."""
    assert classify_outcome(0.9 * L, 0.9 * L, L, True, False, None, final_fraction=0.10) is Outcome.SUCCESS
    assert classify_outcome(0.9 * L, 0.9 * L, L, True, False, None) is Outcome.EARLY_STOPPING


@pytest.mark.parametrize("kwargs, field", [
    (dict(length_m=0.0), "length_m"),
    (dict(final_arc_m=float("nan")), "final_arc_m"),
    (dict(max_arc_reached_m=-0.1), "max_arc_reached_m"),
    (dict(final_fraction=1.5), "final_fraction"),
    (dict(lost_at_arc_m=0.2), "holding_at_end"),
])
def test_bad_inputs_raise_input_error_naming_the_field(kwargs, field):
    """Invalid arguments raise InputError naming the offending field."""
    args = dict(max_arc_reached_m=0.5, final_arc_m=0.5, length_m=L, holding_at_end=True, collision=False,
                lost_at_arc_m=None)
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        classify_outcome(**args)
    assert exc.value.name == field


def test_completion_ratio_uses_loss_point_and_clips():
    """Completion ratio is ||p_T - p_0|| / L from the final or loss point, clipped to [0, 1]."""
    assert completion_ratio(0.4, L) == pytest.approx(0.5)
    assert completion_ratio(0.7, L, lost_at_arc_m=0.2) == pytest.approx(0.25)
    assert completion_ratio(0.9, L) == 1.0


@pytest.mark.parametrize("k, n, lo, hi", [
    (8, 10, 0.490, 0.943),    # paper Tab. 2: 80.0 % [49.0, 94.3]
    (9, 10, 0.596, 0.982),    # 90.0 % [59.6, 98.2]
    (32, 40, 0.652, 0.895),   # paper Tab. 1: 80.0 % [65.2, 89.5]
    (26, 40, 0.495, 0.779),   # 65.0 % [49.5, 77.9]
    (0, 10, 0.0, 0.278),
    (10, 10, 0.722, 1.0),
])
def test_wilson_interval_matches_known_values(k, n, lo, hi):
    """Wilson 95 % intervals match the values printed in the paper's tables."""
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=6e-4)


def test_wilson_interval_handles_zero_trials_and_rejects_bad_counts():
    """n = 0 gives (0, 1); k > n raises InputError."""
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(InputError):
        wilson_interval(3, 2)


def test_evaluate_trial_sets_success_time_only_for_successes():
    """evaluate_trial fills success_time_s (the stop time when given) for successes and None otherwise."""
    ok = evaluate_trial("cable", 1, max_arc_reached_m=0.78, final_arc_m=0.78, length_m=L, holding_at_end=True,
                        collision=False, lost_at_arc_m=None, duration_s=12.5)
    bad = evaluate_trial("cable", 2, max_arc_reached_m=0.3, final_arc_m=0.3, length_m=L, holding_at_end=False,
                         collision=False, lost_at_arc_m=0.3, duration_s=4.0)
    assert ok.outcome is Outcome.SUCCESS and ok.success_time_s == 12.5
    assert bad.outcome is Outcome.OBJECT_DROPPING and bad.success_time_s is None
    assert bad.completion_ratio == pytest.approx(0.375)
    held = evaluate_trial("cable", 3, max_arc_reached_m=0.78, final_arc_m=0.78, length_m=L, holding_at_end=True,
                          collision=False, lost_at_arc_m=None, duration_s=12.5, completed_at_s=11.9)
    assert held.success_time_s == 11.9 and held.duration_s == 12.5


def test_outcome_table_counts_rates_and_round_trips_json():
    """The table counts each class per object and overall, with Wilson intervals, and is JSON-friendly."""
    trials = [TrialResult("shoelace", i, Outcome.SUCCESS, 1.0, 10.0 + i, 10.0 + i) for i in range(8)]
    trials += [TrialResult("shoelace", 8, Outcome.EARLY_STOPPING, 0.6, None, 9.0),
               TrialResult("shoelace", 9, Outcome.OVER_TRACING, 1.0, None, 11.0),
               TrialResult("towel", 0, Outcome.OBJECT_DROPPING, 0.2, None, 3.0)]
    table = outcome_table(trials)
    shoe = table["objects"]["shoelace"]
    assert shoe["n"] == 10 and shoe["counts"]["success"] == 8 and shoe["counts"]["over_tracing"] == 1
    assert shoe["success_interval"] == pytest.approx([0.490, 0.943], abs=6e-4)
    assert shoe["success_time_mean_s"] == pytest.approx(13.5)
    assert table["overall"]["n"] == 11 and table["overall"]["counts"]["object_dropping"] == 1
    again = outcome_table(json.loads(json.dumps([t.to_dict() for t in trials])))
    assert again == json.loads(json.dumps(table))
    text = format_outcome_table(table)
    assert "80.0% [49.0,  94.3]" in text and "overall" in text and "1/10" in text


def test_trial_result_rejects_inconsistent_success_time():
    """A success without a success time (or a failure with one) is rejected."""
    with pytest.raises(InputError):
        TrialResult("cable", 0, Outcome.SUCCESS, 1.0, None, 5.0)
    with pytest.raises(InputError):
        TrialResult("cable", 0, "early_stopping", 0.5, 5.0, 5.0)


def test_outcomes_cover_the_paper_classes_in_table_order():
    """The five classes appear in the paper's table order with their string values."""
    assert [o.value for o in OUTCOMES] == ["success", "robot_collision", "early_stopping", "over_tracing",
                                           "object_dropping"]


def test_outcome_table_pools_seen_and_unseen_presets_when_both_ran():
    """Seen and unseen presets get a pooled row each (the paper's IV-E claim); one kind alone gets none."""
    trials = [TrialResult("cable", i, Outcome.SUCCESS if i < 3 else Outcome.OBJECT_DROPPING, 1.0 if i < 3 else 0.4,
                          10.0 if i < 3 else None, 10.0) for i in range(4)]
    trials += [TrialResult("towel", i, Outcome.SUCCESS, 1.0, 12.0, 12.0) for i in range(2)]
    trials += [TrialResult("napkin", i, Outcome.SUCCESS if i == 0 else Outcome.OVER_TRACING, 1.0,
                           9.0 if i == 0 else None, 9.0) for i in range(3)]
    trials += [TrialResult("my_cable", 0, Outcome.SUCCESS, 1.0, 8.0, 8.0)]   # not a preset: in neither group
    table = outcome_table(trials)
    seen, unseen = table["groups"]["seen"], table["groups"]["unseen"]
    assert list(table["groups"]) == ["seen", "unseen"]
    assert seen["n"] == 6 and seen["counts"]["success"] == 5 and seen["counts"]["object_dropping"] == 1
    assert unseen["n"] == 3 and unseen["counts"]["over_tracing"] == 2
    assert unseen["success_interval"] == pytest.approx(list(wilson_interval(1, 3)))
    assert table["overall"]["n"] == 10
    text = format_outcome_table(table)
    assert [line.split()[0] for line in text.splitlines()[2:] if not line.startswith("-")] == [
        "cable", "towel", "napkin", "my_cable", "seen", "unseen", "overall"]
    assert outcome_table(trials[:6])["groups"] == {}
    assert "seen" not in format_outcome_table(outcome_table(trials[:6]))


def test_plot_groups_put_seen_unseen_before_overall():
    """The eval plot's bars: objects, then the pooled seen/unseen rows, then overall."""
    from vitac.runtime.evaluation.plot import groups_from_table

    trials = [TrialResult("cable", 0, Outcome.SUCCESS, 1.0, 9.0, 9.0),
              TrialResult("rope", 0, Outcome.OVER_TRACING, 1.0, None, 9.0)]
    assert list(groups_from_table(outcome_table(trials))) == ["cable", "rope", "seen", "unseen", "overall"]
    assert list(groups_from_table(outcome_table(trials[:1]))) == ["cable"]
