"""Rotation helpers over batches of 3x3 matrices (vectorised, radians).

Thin wrappers around ``scipy.spatial.transform.Rotation`` for what the model
needs and scipy lacks: orthonormal frames from two directions and the
swing-twist decomposition about a fixed axis.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def normalize(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Unit vectors along the last axis (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Rotations whose columns are (primary, secondary made orthogonal, cross).

    Args:
        primary: (..., 3) directions, any length > 0.
        secondary: (..., 3) directions not parallel to ``primary``.

    Returns:
        (..., 3, 3) rotation matrices mapping e1 to ``primary`` and e2 into
        the plane of ``primary`` and ``secondary``.
    """
    p = normalize(primary)
    s = normalize(secondary - np.sum(secondary * p, axis=-1, keepdims=True) * p)
    return np.stack([p, s, np.cross(p, s)], axis=-1)


def about_vertical(angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by ``angle`` (N,) radians about the vertical (+Y), taking +Z towards +X."""
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians between direction vectors along the last axis."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.arctan2(cross, np.sum(a * b, axis=-1))


def swing_twist(matrices: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split rotations R = swing @ twist, twist about ``axis``.

    Args:
        matrices: (N, 3, 3) rotations.
        axis: (3,) unit twist axis.

    Returns:
        swing rotation vectors (N, 3) (perpendicular to ``axis``, radians)
        and twist angles (N,) in radians, in (-pi, pi].
    """
    quat = Rotation.from_matrix(matrices).as_quat()  # x, y, z, w
    quat *= np.where(quat[:, 3:] < 0, -1.0, 1.0)
    v, w = quat[:, :3], quat[:, 3]
    along = v @ axis
    twist_angle = 2.0 * np.arctan2(along, w)
    # swing = q * twist^-1, twist^-1 = (-sin(θ/2) axis, cos(θ/2)): the quaternion product written out
    # (scipy's ``Rotation.__mul__`` and ``inv`` cost 0.1-0.2 ms a call on these small batches)
    s, c = np.sin(twist_angle / 2), np.cos(twist_angle / 2)
    swing = np.column_stack([c[:, None] * v - (s * w)[:, None] * axis - s[:, None] * np.cross(v, axis),
                             w * c + s * along])
    return Rotation.from_quat(swing).as_rotvec(), twist_angle


def least_turn(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) vectors ``v`` turned by the least rotations taking unit vectors ``a`` to ``b`` (N, 3) each
    (Rodrigues about a × b; opposite a and b, whose least rotation is any half turn, turn about an
    axis square to a)."""
    cross, c = np.cross(a, b), np.sum(a * b, axis=-1, keepdims=True)
    length = np.linalg.norm(cross, axis=-1, keepdims=True)
    # square to a, where a and b are (nearly) parallel: a × the basis vector least along a
    square = np.cross(a, np.eye(3)[np.argmin(np.abs(a), axis=-1)])
    k = np.where(length > 1e-9, cross, square) / np.maximum(np.where(length > 1e-9, length, np.linalg.norm(
        square, axis=-1, keepdims=True)), 1e-300)
    sine = np.where(length > 1e-9, length, 0.0)
    return v * c + np.cross(k, v) * sine + k * np.sum(k * v, axis=-1, keepdims=True) * (1 - c)


def from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (radians) to (..., 3, 3) matrices."""
    shape = rotvec.shape[:-1]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(*shape, 3, 3)


def euler_angles(matrices: np.ndarray, order: str) -> np.ndarray:
    """(N, 3) Euler angles (radians, in x, y, z order, each within ±180°) of rotations (N, 3, 3) as Blender
    reads them (``mathutils.Matrix.to_euler``, a Limit Rotation): ``order`` ``"XYZ"`` turns about X first,
    then Y, then Z, about fixed axes (scipy's extrinsic ``"xyz"``); of the two sets of angles that give a
    rotation (the middle angle within ±90° or beyond), the one whose absolute angles sum the less, the
    first on a tie."""
    sequence = order.lower()
    first = Rotation.from_matrix(matrices).as_euler(sequence)  # in the sequence's order, the middle within ±90°
    second = first * [1.0, -1.0, 1.0] + np.pi  # the same rotation: (a + 180°, 180° - b, c + 180°), wrapped
    second = np.pi - np.mod(np.pi - second, 2 * np.pi)
    pick = np.abs(first).sum(axis=1) > np.abs(second).sum(axis=1)
    angles = np.where(pick[:, None], second, first)
    return angles[:, [sequence.index(a) for a in "xyz"]]


def from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """(N, 3, 3) rotations of Euler angles (N, 3) (radians, in x, y, z order) in Blender's convention
    (``euler_angles``' inverse)."""
    sequence = order.lower()
    return Rotation.from_euler(sequence, angles[:, ["xyz".index(a) for a in sequence]]).as_matrix()


def turn_to_y(up: np.ndarray) -> np.ndarray:
    """(3, 3) the quarter or half turn taking the signed axis ``up`` to +Y, about X or Z (exact: its
    entries are 0 and ±1)."""
    if up[1] != 0:
        return np.eye(3) if up[1] > 0 else np.diag([1.0, -1.0, -1.0])
    return np.rint(from_rotvec(np.cross(up, [0.0, 1.0, 0.0]) * (np.pi / 2)))
