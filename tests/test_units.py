"""core.units: the unit of a character recognised from its leg length."""

from __future__ import annotations

import itertools
import math

import pytest

from core.bvh import read_bvh
from core.cli import character_model
from core.units import LEG_RANGE_M, UNITS, UnitGuess, guess_unit

# thigh + shin of a short (1.5 m, short-legged) and a tall (2.0 m, long-legged) person, metres
SHORT_LEG_M, TALL_LEG_M = 0.45 * 1.5, 0.557 * 2.0  # the long: CC base proportions, 2.0 m tall


@pytest.mark.parametrize("name", UNITS)
@pytest.mark.parametrize("leg_m", [SHORT_LEG_M, 0.85, TALL_LEG_M])
def test_each_unit_is_recognised_for_human_legs(name, leg_m):
    guess = guess_unit(leg_m / UNITS[name])
    assert guess == UnitGuess(UNITS[name], name, True, UNITS[name], UNITS[name])


def test_units_are_far_enough_apart_to_be_unambiguous():
    low, high = LEG_RANGE_M
    assert low < SHORT_LEG_M and TALL_LEG_M < high
    scales = sorted(UNITS.values())
    assert min(b / a for a, b in itertools.pairwise(scales)) > high / low


@pytest.mark.parametrize("name, unit, leg", [
    ("cmu_115_02_pickup_box_bend_waist_30fps.bvh", "cmu", 15.013),
    ("cmu_115_06_pickup_box_bend_knees_30fps.bvh", "cmu", 15.013),
    ("cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh", "cm", 97.492),
    ("cmu_002_01_walk_ccbase_60fps.bvh", "cm", 97.492),
])
def test_bundled_characters(shared_data, name, unit, leg):
    model = character_model(read_bvh(shared_data / name))[0]
    assert model.leg_length == pytest.approx(leg, abs=1e-3)
    guess = guess_unit(model.leg_length)
    assert guess.name == unit and guess.exact and guess.metres_per_unit == UNITS[unit]


@pytest.mark.parametrize("leg", [15.0, 16.0, 17.0])
def test_cmu_31_joint_legs(leg):
    assert guess_unit(leg).name == "cmu"


@pytest.mark.parametrize("leg", [5.0, 0.3, 1.5, 22.0, 50.0, 300.0, 5000.0])
def test_no_unit_fits_gives_a_guess_and_a_range(leg):
    guess = guess_unit(leg)
    assert guess.name == "unknown" and not guess.exact
    assert guess.metres_per_unit == pytest.approx(0.85 / leg)
    assert guess.min_metres_per_unit == pytest.approx(0.60 / leg)
    assert guess.max_metres_per_unit == pytest.approx(1.20 / leg)
    assert guess.min_metres_per_unit < guess.metres_per_unit < guess.max_metres_per_unit


def test_several_units_fit_is_not_exact():
    guess = guess_unit(0.8, units={"m": 1.0, "yard": 0.9144, "cm": 0.01})
    assert guess.name == "m|yard" and not guess.exact
    assert (guess.min_metres_per_unit, guess.max_metres_per_unit) == pytest.approx((0.75, 1.5))


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_input(bad):
    with pytest.raises(ValueError, match="leg length must be positive and finite"):
        guess_unit(bad)
    with pytest.raises(ValueError, match="metres per unit must be positive and finite"):
        UnitGuess.given(bad)


def test_given_unit_is_exact():
    assert UnitGuess.given(0.02) == UnitGuess(0.02, "given", True, 0.02, 0.02)
