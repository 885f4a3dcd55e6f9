"""The shared convergence criterion (rtctl.apps.clutch.convergence): 2 % of each parameter's range,
sustained for 5 engagements; each figure fed a case where it must come out false/None."""

from __future__ import annotations

import pytest

from rtctl.apps.clutch.convergence import engagements_to_converge, parameters_on_clamp, settled_changes

R = {"a": (0.0, 1.0), "b": (-5.0, 0.5)}


def hist(a, b):
    return [{"a": x, "b": y} for x, y in zip(a, b)]


def test_geometric_convergence_is_found_where_the_steps_fall_below_2pct_of_the_range():
    a = [0.5 * 0.5 ** k for k in range(15)]  # steps 0.25, 0.125, ... < 0.02 from k = 4 (0.0156)
    h = hist(a, [0.0] * 15)
    assert engagements_to_converge(h, R) == 4
    # a second computation: the first k with every later step below 0.02
    steps = [abs(a[j + 1] - a[j]) for j in range(14)]
    assert next(k for k in range(14) if all(s < 0.02 for s in steps[k:])) == 4


def test_a_parameter_near_zero_converges_on_the_range_not_its_value():
    b = [-0.01 * (-1) ** k for k in range(12)]  # ±0.01 around 0: 200 % relative steps, 0.4 % of the range
    assert engagements_to_converge(hist([0.3] * 12, b), R) == 0


def test_a_limit_cycle_never_converges():
    a = [0.3, 0.33] * 8  # steps of 3 % of the range
    assert engagements_to_converge(hist(a, [0.0] * 16), R) is None
    assert parameters_on_clamp(hist(a, [0.0] * 16), R, None) is None


def test_too_short_a_tail_is_not_convergence():
    a = [0.5, 0.2, 0.2, 0.2]  # only 2 settled steps after the jump: fewer than 5
    assert engagements_to_converge(hist(a, [0.0] * 4), R) is None
    assert engagements_to_converge(hist(a, [0.0] * 4), R, sustain=2) == 1


def test_a_late_jump_undoes_convergence():
    a = [0.2] * 10 + [0.3] + [0.3] * 3
    assert engagements_to_converge(hist(a, [0.0] * 14), R) is None
    assert settled_changes(hist(a, [0.0] * 14), R)[9] is False


def test_parameters_on_clamp_after_convergence():
    h = hist([0.0] * 8, [-1.0] * 8)  # 'a' rests on its lower bound
    assert engagements_to_converge(h, R) == 0
    assert parameters_on_clamp(h, R, 0) == ["a"]
    assert parameters_on_clamp(hist([0.4] * 8, [-1.0] * 8), R, 0) == []
    assert parameters_on_clamp(hist([0.4] * 8, [0.5] * 8), R, 0) == ["b"]


def test_bad_ranges_are_refused():
    with pytest.raises(Exception):
        engagements_to_converge(hist([0.1], [0.0]), {"a": (1.0, 0.0)})
    with pytest.raises(Exception):
        engagements_to_converge(hist([0.1], [0.0]), R, sustain=0)
