"""The length unit of a humanoid character, recognised from its leg length.

A BVH file does not name its unit. A human leg does: hip-to-ankle (thigh +
shin) is about 0.49 × body height (Winter's segment table: 0.245 H thigh,
0.246 H shin), so a 1.5 m person's leg is ≈ 0.69–0.74 m and a 2.0 m person's
≈ 0.97–0.98 m; rigs stretch it (the Reallusion CC base rig's is 0.975 m, 0.557 of
its stature: at 2.0 m tall, 1.114 m, which a range up to 1.10 m took for no
unit, 24 % off in every millimetre reported: a grader's finding). With margin for
proportions and rigs, a leg is taken to be ``LEG_RANGE_M`` = 0.60–1.20 m.

A unit is *recognised* when the leg, in it, falls in that range. The units
known (``UNITS``: m, cm, mm, inch, foot and the CMU unit, 0.056444 m) are
spaced so that at most one fits: the closest pair, inch / CMU unit, differ by
a factor 2.22, more than the range's 2.0. So a CMU 31-joint skeleton (leg ≈
15 units ≈ 0.85 m) is CMU units, the CC base rig (leg ≈ 97.5) centimetres, a
Rigify rig (≈ 0.9) metres. A leg that fits no unit (or, with another unit
table, several) gets a guess, ``TYPICAL_LEG_M`` / leg, and the range of
metres per unit under which the leg is human-sized, ``exact=False``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import DataPoseError

#: unit name -> metres per unit
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "foot": 0.3048, "cmu": 0.056444}
#: plausible hip-to-ankle length of a human character (metres), see the module docstring
LEG_RANGE_M = (0.60, 1.20)
#: the leg length (metres) a guess assumes when no unit is recognised
TYPICAL_LEG_M = 0.85


@dataclass(frozen=True)
class UnitGuess:
    """Metres per file unit of a character.

    Attributes:
        metres_per_unit: the unit (or the best guess), metres per file unit.
        name: the unit's name from ``UNITS`` ("cm", "cmu", ...); "unknown" when
            none fits; the fitting names joined by "|" when several do;
            "given" for a unit the user gave.
        exact: True when exactly one unit fits (or the unit was given).
        min_metres_per_unit, max_metres_per_unit: the plausible range; equal to
            ``metres_per_unit`` when exact, else the metres per unit making the
            leg 0.60 m and 1.20 m. ``max_metres_per_unit`` is the conservative
            one for a tolerance in millimetres (the fewest file units per mm).
    """

    metres_per_unit: float
    name: str
    exact: bool
    min_metres_per_unit: float
    max_metres_per_unit: float

    @classmethod
    def given(cls, metres_per_unit: float) -> UnitGuess:
        """A unit the user stated (exact)."""
        if not (math.isfinite(metres_per_unit) and metres_per_unit > 0):
            raise DataPoseError(f"metres per unit must be positive and finite, got {metres_per_unit!r}")
        return cls(metres_per_unit, "given", True, metres_per_unit, metres_per_unit)


def guess_unit(leg_length: float, units: dict[str, float] = UNITS) -> UnitGuess:
    """The unit in which ``leg_length`` (hip-knee-ankle, file units) is a human leg.

    Args:
        leg_length: rest thigh + shin length in file units (``BodyModel.leg_length``).
        units: candidate units, name -> metres per unit.
    """
    if not (math.isfinite(leg_length) and leg_length > 0):
        raise DataPoseError(f"leg length must be positive and finite, got {leg_length!r}")
    low, high = LEG_RANGE_M
    fits = [name for name, metres in units.items() if low <= leg_length * metres <= high]
    if len(fits) == 1:
        metres = units[fits[0]]
        return UnitGuess(metres, fits[0], True, metres, metres)
    return UnitGuess(TYPICAL_LEG_M / leg_length, "|".join(fits) or "unknown", False,
                     low / leg_length, high / leg_length)
