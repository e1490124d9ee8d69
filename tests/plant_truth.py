"""What the tests know of the reference plants that the package must not: their true parameters.

The identification code chooses its structure from data alone; a test that checks it
against the truth takes the truth from here (PLANT.md's tables, through the plant's own
parameters), never from the package under test.
"""

from __future__ import annotations

from piezolab.identify.degenerate import NormalisedTruth, normalise_truth
from piezolab.plants.xt_stage import XT_AXES


def xt_stage_truth(axis: str = "x") -> NormalisedTruth:
    """:func:`~piezolab.identify.degenerate.normalise_truth` for the ``xt-stage`` axis."""
    a = XT_AXES[axis]
    return normalise_truth([0.0, a.b1], [1.0, -a.a1, -a.a2], [0.0, a.e1, a.e2], [1.0, -a.c1, -a.c2],
                           a.d * (1.0 - a.alpha))
