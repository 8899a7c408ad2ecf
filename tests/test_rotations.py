"""core.rotations: the swing-twist split and the batched conversions."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.rotations import from_rotvec, least_turn, normalize, swing_twist


@pytest.mark.parametrize("axis", [(0.0, 1.0, 0.0), (0.3, 0.9, 0.1), (1.0, 0.0, 0.0)])
def test_swing_twist_recomposes_the_rotation(axis):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    rotations = Rotation.random(200, random_state=3)
    swing, twist = swing_twist(rotations.as_matrix(), axis)
    assert np.abs(swing @ axis).max() < 1e-12  # the swing turns about axes perpendicular to the twist axis
    assert np.all((twist > -np.pi) & (twist <= np.pi))
    recomposed = Rotation.from_rotvec(swing) * Rotation.from_rotvec(twist[:, None] * axis)
    assert np.abs(recomposed.as_matrix() - rotations.as_matrix()).max() < 1e-12


def test_a_pure_twist_has_no_swing_and_a_pure_swing_no_twist():
    axis = np.array([0.0, 1.0, 0.0])
    angles = np.linspace(-3.0, 3.0, 7)
    swing, twist = swing_twist(from_rotvec(angles[:, None] * axis), axis)
    assert np.abs(swing).max() < 1e-12 and np.allclose(twist, angles, atol=1e-12)
    swing, twist = swing_twist(from_rotvec(angles[:, None] * [1.0, 0.0, 0.0]), axis)
    assert np.abs(twist).max() < 1e-12 and np.allclose(swing[:, 0], angles, atol=1e-12)


def test_from_rotvec_keeps_leading_axes():
    vectors = np.random.default_rng(0).normal(size=(2, 5, 3))
    mats = from_rotvec(vectors)
    assert mats.shape == (2, 5, 3, 3)
    assert np.allclose(mats[1, 3], Rotation.from_rotvec(vectors[1, 3]).as_matrix(), atol=1e-15)


def test_least_turn_is_the_least_rotation_even_near_opposite():
    """``rotations.least_turn`` turns vectors by the rotation about a × b taking a to b: as scipy's
    rotation vector gives it, lengths kept, and a real rotation still where a and b are (nearly)
    opposite (a half turn about an axis square to a) or equal."""

    rng = np.random.default_rng(7)
    a, b, v = (normalize(rng.normal(size=(500, 3))) for _ in range(3))
    axis = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(axis, axis=1), np.sum(a * b, axis=1))
    expected = Rotation.from_rotvec(normalize(axis) * angle[:, None]).apply(v)
    np.testing.assert_allclose(least_turn(a, b, v), expected, atol=1e-12)
    for off in (0.0, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4):  # b from opposite a to off it by ``off`` radians
        near = normalize(-a + off * normalize(np.cross(a, v)))
        for w in (a, v, normalize(np.cross(a, v))):
            turned = least_turn(a, near, w)
            np.testing.assert_allclose(np.linalg.norm(turned, axis=1), 1.0, atol=1e-9)
        # there the least rotation's own axis is known to rounding over sin(angle) only: 1e-7
        np.testing.assert_allclose(least_turn(a, near, a), near, atol=1e-7)
        np.testing.assert_allclose(np.sum(least_turn(a, near, v) * near, axis=1), np.sum(v * a, axis=1),
                                   atol=1e-7)  # the angle to the axis is kept
    np.testing.assert_allclose(least_turn(a, a, v), v, atol=1e-15)
