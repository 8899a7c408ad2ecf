"""Blender armature -> ``core.skeleton.Skeleton``.

Conventions (see ``core/skeleton.py``):

- one joint per bone, at the bone's head, named as the bone; a leaf bone also
  gets an end-site joint ``f"{bone.name}_End"`` at its tail;
- joints come in depth-first order (parents before children), each end site
  right after its bone;
- ``rest_rotations[j]`` is the bone's rest frame (``bone.matrix_local``)
  relative to its parent bone's; ``offsets[j]`` is the joint's position in
  its parent bone's rest frame;
- roots carry the armature object's placement in the core world
  (:func:`core_frame`): Blender's Z-up world turned to the core's Y-up
  (``X = Blender X, Y = Blender Z, Z = -Blender Y``: a -90 degree rotation
  about X). Units are Blender scene units (metres).

The object's world matrix ``M = [W | t]`` may scale, mirror or (through its
parents) shear. Blender poses the bones rigidly in the armature's own space,
then applies ``M``; the core's forward kinematics is rigid too, so the core
world is the armature space placed by a *similarity* (:func:`core_frame`),
and target positions come in through :func:`world_to_core`, the affine map
of the world onto it. A pose then meets its targets in the core exactly when
it does in Blender, whatever ``W``. When ``W`` is a rotation times a uniform
scale, the similarity is ``M`` itself and :func:`world_to_core` is
:data:`BLENDER_TO_CORE`.

Gravity is the world's: the core's vertical (Y) is the armature direction
that ``M`` maps onto the world's Z, so a tilted rig stands tilted in the
world and is balanced (or not) as it stands there. Balance is exact when that
direction is also the one heights grow along in the armature space (the
world's vertical is a principal axis of ``W``: always for a uniform scale or
a mirror, for a non-uniform scale when the scaled axes include the
vertical); otherwise the matrix shears the vertical and
:func:`transform_refusal` says why DataPose refuses it.

This module reads bpy data only through its attributes and never imports bpy,
so it can be imported without Blender.
"""

from __future__ import annotations

import numpy as np

# Imported through the extension root package, never as top-level ``core``:
# installed this is ``bl_ext.<repo>.datapose.core``, in tests ``datapose.core``
# (tests/conftest.py imports the checkout as package ``datapose``).
from ..core.errors import DataPoseError
from ..core.skeleton import Skeleton

#: Blender world (Z up) -> core world (Y up): rotation of -90 degrees about X.
BLENDER_TO_CORE = np.array([[1.0, 0.0, 0.0],
                            [0.0, 0.0, 1.0],
                            [0.0, -1.0, 0.0]])

END_SUFFIX = "_End"
#: prefix of a Rigify-generated rig's original (metarig) bones
ORG_PREFIX = "ORG-"


def armature_world_to_core(value) -> np.ndarray:
    """Blender world (Z up) -> core world (Y up) for a point/direction (3,), a
    rotation (3, 3) or a transform (4, 4) (e.g. ``obj.matrix_world``)."""
    a = np.asarray(value, dtype=float)
    if a.shape in ((3,), (3, 3)):
        return BLENDER_TO_CORE @ a
    if a.shape == (4, 4):
        c = np.eye(4)
        c[:3, :3] = BLENDER_TO_CORE
        return c @ a
    raise ValueError(f"expected a (3,), (3, 3) or (4, 4) array, got shape {a.shape}")


def _rotation_part(m3: np.ndarray) -> np.ndarray:
    """Nearest rotation to a 3x3 matrix (polar decomposition; strips scale)."""
    u, _, vt = np.linalg.svd(m3)
    r = u @ vt
    if np.linalg.det(r) < 0:  # mirrored object: keep a proper rotation
        u[:, -1] *= -1
        r = u @ vt
    return r


#: largest angle (radians) between the armature directions the world's vertical projects along (W^-1 z) and
#: heights grow along (W^T z); beyond it the object's matrix shears the vertical
VERTICAL_TOLERANCE = 1e-4


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (not opposite)."""
    v, c = np.cross(a, b), float(a @ b)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _vertical_in_armature(w: np.ndarray) -> np.ndarray:
    """Unit armature direction that ``w`` maps onto the world's vertical (Blender Z)."""
    d = np.linalg.solve(w, np.array([0.0, 0.0, 1.0]))
    return d / np.linalg.norm(d)


def _invertible(m: np.ndarray) -> bool:
    """Whether the 3x3 part of ``m`` is finite and not (nearly) singular."""
    s = np.linalg.svd(m[:3, :3], compute_uv=False) if np.isfinite(m).all() else np.zeros(3)
    return bool(s[-1] > 1e-9 * s[0])


def transform_refusal(armature_object) -> str | None:
    """Why the object's world matrix cannot be handled exactly (None: it can, see the module docstring).

    Refused: a singular or non-finite matrix (a zero scale); a matrix that shears the
    vertical (a non-uniform scale whose axes, as the object is turned, do not include the
    world's vertical: balance would be judged on a slanted ground); a non-uniform scale on a
    Rigify-generated rig (:func:`body_bones`), whose world-space constraints then stretch
    its bones out of the rigid pose the model gives them.
    """
    m = np.array(armature_object.matrix_world, dtype=float)
    scale = tuple(round(float(v), 4) for v in armature_object.scale)
    what = f"armature {armature_object.name!r} (scale {scale}" + (
        ", with its parents')" if armature_object.parent is not None else ")")
    if not _invertible(m):
        return f"{what} has a zero or invalid scale: give every axis a non-zero scale"
    w = m[:3, :3]
    s = np.linalg.svd(w, compute_uv=False)
    if s[-1] < s[0] * (1.0 - 1e-6) and body_bones(armature_object) is not None:
        return (f"{what} is a Rigify-generated rig scaled non-uniformly: its constraints, which work in world "
                "space, would stretch its bones; make the object's scale uniform")
    h = w.T @ np.array([0.0, 0.0, 1.0])
    angle = float(np.arccos(np.clip(_vertical_in_armature(w) @ h / np.linalg.norm(h), -1.0, 1.0)))
    if angle > VERTICAL_TOLERANCE:
        return (f"{what} is scaled non-uniformly along axes turned away from the world's vertical "
                f"({np.degrees(angle):.2f} degrees of shear): DataPose cannot judge balance on it; apply "
                "the scale (Object > Apply > Scale) or make it uniform")
    return None


def require_exact_transform(armature_object) -> None:
    """Raise DataPoseError with :func:`transform_refusal`'s reason, if any."""
    reason = transform_refusal(armature_object)
    if reason is not None:
        raise DataPoseError(reason)


def core_frame(armature_object) -> np.ndarray:
    """(4, 4) armature space -> core world: ``C @ [sigma Q | t]``, the object's world matrix
    ``M = [W | t]`` made a similarity that keeps the world's vertical.

    ``sigma`` is the largest stretch of ``W`` (a distance in the core is never shorter than in
    the world); ``Q`` is the proper rotation nearest ``W`` (a mirrored ``W`` first loses its
    mirror by a reflection that keeps the vertical), turned so that the armature direction ``M``
    maps onto the world's vertical is the core's Y. For ``W`` a rotation times a uniform scale,
    ``sigma Q = W``. ``C`` is :data:`BLENDER_TO_CORE`. Raises DataPoseError for a singular matrix.
    """
    m = np.array(armature_object.matrix_world, dtype=float)
    if not _invertible(m):
        raise DataPoseError(transform_refusal(armature_object))
    w = m[:3, :3]
    up = np.array([0.0, 0.0, 1.0])
    d = _vertical_in_armature(w)
    if np.linalg.det(w) < 0:  # reflect about a plane holding the vertical (the armature axis most across it)
        u = np.eye(3)[int(np.argmin(np.abs(d)))]
        u = u - (u @ d) * d
        u /= np.linalg.norm(u)
        w = w @ (np.eye(3) - 2.0 * np.outer(u, u))
    base = _rotation_part(w)
    q = _rotation_taking(base @ d, up) @ base
    frame = np.eye(4)
    frame[:3, :3] = BLENDER_TO_CORE @ (np.linalg.svd(w, compute_uv=False)[0] * q)
    frame[:3, 3] = BLENDER_TO_CORE @ m[:3, 3]
    return frame


def world_to_core(armature_object) -> np.ndarray:
    """(4, 4) Blender world -> the armature's core world (:func:`core_frame` after the inverse world matrix):
    where targets, given in the world, go. :data:`BLENDER_TO_CORE` (as 4x4) unless the object scales
    non-uniformly or mirrors."""
    return core_frame(armature_object) @ np.linalg.inv(np.array(armature_object.matrix_world, dtype=float))


def core_to_world(armature_object) -> np.ndarray:
    """(4, 4) the armature's core world -> Blender world (the inverse of :func:`world_to_core`)."""
    return np.array(armature_object.matrix_world, dtype=float) @ np.linalg.inv(core_frame(armature_object))


def body_bones(armature_object) -> set[str] | None:
    """The bones the body model is built from: every bone (None), or, on a Rigify-generated rig
    (``data["rig_id"]`` and ``ORG-`` bones), its ``ORG-`` chain.

    A generated rig's ORG bones are the metarig's bones, one per body segment,
    and follow the controls the animator keys; its DEF bones (which deform the
    mesh) copy them, split into twist segments; its MCH bones are machinery.
    """
    arm = armature_object.data
    if "rig_id" not in arm:
        return None
    org = {b.name for b in arm.bones if b.name.startswith(ORG_PREFIX)}
    return org or None


def _point_key(p, step: float) -> tuple:
    """A rest position rounded to ``step`` (points that coincide compare equal)."""
    return tuple(round(float(c) / step) for c in p)


def _is_descendant(bone, ancestor) -> bool:
    p = bone.parent
    while p is not None:
        if p == ancestor:
            return True
        p = p.parent
    return False


def skeleton_from_armature(armature_object, *, use_deform_only: bool = False,
                           bones: set[str] | None | str = "body") -> Skeleton:
    """Build the rest skeleton of a Blender armature object in its core Y-up world (:func:`core_frame`).

    Args:
        armature_object: a ``bpy.types.Object`` whose ``data`` is an Armature.
        use_deform_only: keep only bones with ``use_deform``.
        bones: keep only these bones; None: all; "body" (default): :func:`body_bones`
            (all, or a Rigify-generated rig's ORG chain).

    When bones are left out, a kept bone's parent is its nearest kept
    ancestor; if it has none (control bones interleave a generated rig's
    chain), the kept bone whose tail is at its head (a chain continued
    through other bones), else none. A kept bone with no kept descendants
    counts as a leaf (gets an end site).

    Returns:
        The Skeleton; joint names equal bone names (plus ``<leaf>_End``).
    """
    arm = getattr(armature_object, "data", None)
    if arm is None or not hasattr(arm, "bones"):
        raise TypeError(f"{getattr(armature_object, 'name', armature_object)!r} is not an armature object")

    frame = core_frame(armature_object)
    world_rot = _rotation_part(frame[:3, :3])  # C @ Q

    def to_core_point(p_local) -> np.ndarray:
        return frame[:3, :3] @ np.asarray(p_local, dtype=float) + frame[:3, 3]

    if bones == "body":
        bones = body_bones(armature_object)
    bones = [b for b in arm.bones if (b.use_deform or not use_deform_only) and (bones is None or b.name in bones)]
    kept = {b.name for b in bones}
    if use_deform_only and not bones:
        raise ValueError(f"armature {armature_object.name!r} has no deform bones")
    # rounded tail position -> kept bone (chains continued through left-out bones); 1e-4 of a bone
    step = max(float(np.median([b.length for b in bones])) if bones else 1.0, 1e-9) * 1e-4
    tails = {}
    for b in bones:
        tails.setdefault(_point_key(b.tail_local, step), b)

    def kept_parent(b):
        p = b.parent
        while p is not None and p.name not in kept:
            p = p.parent
        if p is None and b.parent is not None:
            p = tails.get(_point_key(b.head_local, step))
            if p is not None and (p == b or _is_descendant(p, b)):
                p = None
        return p

    children: dict[str | None, list] = {}
    for b in bones:  # arm.bones order is stable; keep it among siblings
        p = kept_parent(b)
        children.setdefault(None if p is None else p.name, []).append(b)

    names: list[str] = []
    parents: list[int] = []
    positions: list[np.ndarray] = []   # core world
    rotations: list[np.ndarray] = []   # core world (bone rest frames)
    end_site: list[bool] = []

    stack = [(b, -1) for b in reversed(children.get(None, []))]
    while stack:
        b, parent_index = stack.pop()
        j = len(names)
        # float32 bone matrices: re-orthonormalise so that FK telescopes exactly
        rot = world_rot @ _rotation_part(np.array(b.matrix_local, dtype=float)[:3, :3])
        names.append(b.name)
        parents.append(parent_index)
        positions.append(to_core_point(b.head_local))
        rotations.append(rot)
        end_site.append(False)
        kids = children.get(b.name, [])
        if not kids:
            names.append(b.name + END_SUFFIX)
            parents.append(j)
            positions.append(to_core_point(b.tail_local))
            rotations.append(rot)
            end_site.append(True)
        stack.extend((c, j) for c in reversed(kids))

    n = len(names)
    positions_a = np.array(positions).reshape(n, 3)
    rotations_a = np.array(rotations).reshape(n, 3, 3)
    offsets = np.empty((n, 3))
    rest = np.empty((n, 3, 3))
    for j, p in enumerate(parents):
        if p < 0:
            offsets[j] = positions_a[j]
            rest[j] = rotations_a[j]
        else:
            offsets[j] = rotations_a[p].T @ (positions_a[j] - positions_a[p])
            rest[j] = rotations_a[p].T @ rotations_a[j]
    return Skeleton(names=tuple(names), parents=np.array(parents), offsets=offsets,
                    rest_rotations=rest, end_site=np.array(end_site))
