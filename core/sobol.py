"""Scrambled Sobol' points without ``scipy.stats`` (whose import is a third of the CLI's start-up).

The same points as ``scipy.stats.qmc.Sobol(d, scramble=True, seed=seed).random_base2(m)``
(tests/test_sobol.py compares them): Joe and Kuo's direction numbers (the
``new-joe-kuo-6.21201`` set scipy ships, first ``MAX_DIM`` dimensions),
Bratley and Fox's recurrence, a left linear matrix scramble plus a digital
shift drawn from ``numpy.random.default_rng(seed)`` in scipy's order, and the
Gray-code order of points. 30 bits per coordinate.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

BITS = 30
#: primitive polynomials (with the leading and trailing 1) and initial direction numbers, per dimension
_POLY = (1, 3, 7, 11, 13, 19, 25, 37, 41)
_VINIT = ((), (1,), (1, 3), (1, 3, 1), (1, 1, 1), (1, 1, 3, 3), (1, 3, 5, 13), (1, 1, 5, 5, 17), (1, 1, 5, 5, 5))
MAX_DIM = len(_POLY)


def _direction_numbers(dim: int) -> np.ndarray:
    """(dim, BITS) direction numbers v[d, j], scaled to the leading bit."""
    v = np.zeros((dim, BITS), np.int64)
    v[0] = 1
    for d in range(1, dim):
        p, m = _POLY[d], _POLY[d].bit_length() - 1
        v[d, :m] = _VINIT[d]
        for j in range(m, BITS):
            new = v[d, j - m]
            for k in range(m):
                if (p >> (m - 1 - k)) & 1:
                    new ^= v[d, j - k - 1] << (k + 1)
            v[d, j] = new
    return v << (BITS - 1 - np.arange(BITS))


@lru_cache(maxsize=256)
def sobol(dim: int, m: int, seed: int) -> np.ndarray:
    """(2**m, dim) scrambled Sobol' points in [0, 1) (cached: a regenerate draws the same points again;
    read-only)."""
    if not 1 <= dim <= MAX_DIM:
        raise ValueError(f"Sobol' dimension {dim} outside 1..{MAX_DIM}")
    rng = np.random.default_rng(seed)
    bit_values = np.int64(1) << np.arange(BITS)
    shift = rng.integers(2, size=(dim, BITS)) @ bit_values
    lower = np.tril(rng.integers(2, size=(dim, BITS, BITS)))
    lower[:, np.arange(BITS), np.arange(BITS)] = 1
    # scramble: output bit BITS-1-p of v[d, j] is the parity of row p of lower (read from its last column
    # as bit 0) and v[d, j]'s bits
    v = _direction_numbers(dim)
    v_bits = (v[:, :, None] >> np.arange(BITS)) & 1                       # (dim, BITS j, BITS k)
    out_bits = np.einsum("dpk,djk->djp", lower[:, :, ::-1], v_bits) % 2   # (dim, BITS j, BITS p)
    v = out_bits @ (np.int64(1) << (BITS - 1 - np.arange(BITS)))
    # point i is the shift xor the direction numbers of the bits of i's Gray code
    index = np.arange(2 ** m)
    gray_bits = ((index ^ (index >> 1))[:, None] >> np.arange(BITS)) & 1     # (n, BITS)
    points = np.broadcast_to(shift, (len(index), dim)).copy()
    for b in range(max(m, 1)):
        points ^= np.where(gray_bits[:, b, None] == 1, v[:, b], 0)
    points = points / 2.0 ** BITS
    points.flags.writeable = False
    return points
