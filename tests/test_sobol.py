"""core.sobol: the same scrambled Sobol' points as scipy.stats.qmc.Sobol, without importing scipy.stats."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import qmc

from core.sobol import MAX_DIM, sobol


@pytest.mark.parametrize("dim", [1, 2, 5, MAX_DIM])
@pytest.mark.parametrize("m", [0, 1, 4, 8, 11])
@pytest.mark.parametrize("seed", [0, 1, 7, 2**31 + 5])
def test_points_equal_scipys(dim, m, seed):
    expected = qmc.Sobol(dim, scramble=True, seed=seed).random_base2(m)
    np.testing.assert_array_equal(sobol(dim, m, seed), expected)


def test_points_are_a_balanced_net():
    """Each coordinate of 2**m points hits every interval [k, k+1) / 2**m exactly once."""
    points = sobol(MAX_DIM, 6, 3)
    for column in points.T:
        assert sorted(np.floor(column * 64).astype(int)) == list(range(64))


def test_dimension_outside_the_table_is_refused():
    with pytest.raises(ValueError, match="dimension 10"):
        sobol(MAX_DIM + 1, 3, 0)


def test_the_cli_does_not_import_scipy_stats():
    code = "import sys, core.cli; print('scipy.stats' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "False"
