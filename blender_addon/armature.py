"""Blender armature -> ``core.skeleton.Skeleton``.

Conventions (see ``core/skeleton.py``):

- one joint per bone, at the bone's head, named as the bone; a leaf bone also
  gets an end-site joint ``f"{bone.name}_End"`` at its tail;
- joints come in depth-first order (parents before children), each end site
  right after its bone;
- ``rest_rotations[j]`` is the bone's rest frame (``bone.matrix_local``)
  relative to its parent bone's; ``offsets[j]`` is the joint's position in
  its parent bone's rest frame;
- roots carry the armature space stood upright in the core world
  (:func:`core_frame`), turned to the core's Y-up the way Blender's Z-up
  world is (``X = Blender X, Y = Blender Z, Z = -Blender Y``: a -90 degree
  rotation about X). Units are Blender units (scene units), times the
  object's largest scale.

The object's world matrix ``M = [W | t]`` may move, turn, scale, mirror or
(through its parents) shear, and may change from frame to frame (an
animated object or parent). Blender poses the bones rigidly in the
armature's own space, then applies ``M``; the core's forward kinematics is
rigid too, so the core world is the armature space placed by a
*similarity* that does not depend on where the object is or which way it
faces (:func:`core_frame`), and each keyframe's targets come in through
:func:`world_to_core` at that keyframe's ``M``, the affine map of the world
onto it. A pose then meets its targets in the core exactly when it does in
Blender, whatever ``M``, and a character turned or moved as an object is
solved exactly as one that is not.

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
from ..core.config import ADDON
from ..core.errors import DataPoseError
from ..core.skeleton import Skeleton

#: Blender world (Z up) -> core world (Y up): rotation of -90 degrees about X.
BLENDER_TO_CORE = np.array([[1.0, 0.0, 0.0],
                            [0.0, 0.0, 1.0],
                            [0.0, -1.0, 0.0]])

END_SUFFIX = "_End"
#: prefix of a Rigify-generated rig's original (metarig) bones
ORG_PREFIX = "ORG-"
#: Rigify's FK/IK switch: custom property and its FK value (the bake sets it so, ``controls``)
SWITCH, SWITCH_FK = "IK_FK", 1.0


def _rotation_part(m3: np.ndarray) -> np.ndarray:
    """Nearest rotation to each 3x3 matrix of ``m3`` (..., 3, 3) (polar decomposition; strips scale)."""
    u, _, vt = np.linalg.svd(m3)
    # a mirrored matrix: keep a proper rotation
    u[..., :, -1] *= np.where(np.linalg.det(u @ vt) < 0, -1.0, 1.0)[..., None]
    return u @ vt




def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (opposite ones: a half turn
    about the axis most across them)."""
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-9:
        u = np.eye(3)[int(np.argmin(np.abs(a)))]
        u = u - (u @ a) * a
        u /= np.linalg.norm(u)
        return 2.0 * np.outer(u, u) - np.eye(3)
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


def transform_refusal(armature_object, matrix=None) -> str | None:
    """Why the object's world matrix cannot be handled exactly (None: it can, see the module docstring).

    Refused: a singular or non-finite matrix (a zero scale); a matrix that shears the
    vertical (a non-uniform scale whose axes, as the object is turned, do not include the
    world's vertical: balance would be judged on a slanted ground); a non-uniform scale on a
    Rigify-generated rig (:func:`body_bones`), whose world-space constraints then stretch
    its bones out of the rigid pose the model gives them. ``matrix``: the object's world matrix at
    another frame (default the current ``matrix_world``).
    """
    m = np.array(armature_object.matrix_world if matrix is None else matrix, dtype=float)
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
    if angle > ADDON.vertical_tolerance:
        return (f"{what} is scaled non-uniformly along axes turned away from the world's vertical "
                f"({np.degrees(angle):.2f} degrees of shear): DataPose cannot judge balance on it; apply "
                "the scale (Object > Apply > Scale) or make it uniform")
    return None


def require_exact_transform(armature_object) -> None:
    """Raise DataPoseError with :func:`transform_refusal`'s reason, if any."""
    reason = transform_refusal(armature_object)
    if reason is not None:
        raise DataPoseError(reason)


def require_one_vertical(armature_object, frames, matrices) -> None:
    """Raise DataPoseError unless the object's world ``matrices`` (F, 4, 4) at ``frames`` can each be
    solved exactly (:func:`transform_refusal`) and keep the armature direction the world's vertical
    maps from (:func:`core_frame`'s up) within ``AddonConfig.vertical_tolerance`` of the current one: the core
    poses the body in one upright armature space, so an object tilting over time would be balanced
    on a slanted ground (moving, turning about the vertical and scaling are fine)."""
    up = _vertical_in_armature(np.array(armature_object.matrix_world, dtype=float)[:3, :3])
    for f, m in zip(frames, matrices, strict=True):
        reason = transform_refusal(armature_object, m)
        if reason is not None:
            raise DataPoseError(f"at frame {f}: {reason}")
        angle = float(np.arccos(np.clip(_vertical_in_armature(m[:3, :3]) @ up, -1.0, 1.0)))
        if angle > ADDON.vertical_tolerance:
            raise DataPoseError(f"armature {armature_object.name!r} (or a parent, a bone above its root-motion "
                                f"bone, or an object its root bone follows by a Child Of) tilts over time: at "
                                f"frame {f} its up is "
                                f"{np.degrees(angle):.2f} degrees from the current frame's object up, and DataPose "
                                "judges balance on one vertical; animate it only by moving, turning about the "
                                "vertical and scaling")


def core_frame(armature_object, matrix=None) -> np.ndarray:
    """(4, 4) armature space -> core world: ``C @ sigma Q``, the armature's own space stood upright.

    ``Q`` is the smallest rotation taking the armature direction that the object's world matrix
    ``M = [W | t]`` (``matrix``, default the current ``matrix_world``) maps onto the world's vertical
    to the armature's Z, ``sigma`` the largest stretch of ``W`` (a distance in the core is never
    shorter than in the world), ``C`` :data:`BLENDER_TO_CORE`. The object's heading, position and
    mirror are not in it: the core poses the body in the armature's own space, and each keyframe's
    targets reach that space through the object's matrix at that keyframe (:func:`world_to_core`),
    so a character turned, moved or animated as an object is solved the same way. Raises
    DataPoseError for a singular matrix.
    """
    m = np.array(armature_object.matrix_world if matrix is None else matrix, dtype=float)
    if not _invertible(m):
        raise DataPoseError(transform_refusal(armature_object))
    w = m[:3, :3]
    frame = np.eye(4)
    frame[:3, :3] = BLENDER_TO_CORE @ (np.linalg.svd(w, compute_uv=False)[0]
                                       * _rotation_taking(_vertical_in_armature(w), np.array([0.0, 0.0, 1.0])))
    return frame


def world_to_core(armature_object, matrix=None) -> np.ndarray:
    """(4, 4) Blender world -> the armature's core world: the object's world matrix (``matrix``, at a
    keyframe; default the current ``matrix_world``) inverted, then the current :func:`core_frame`
    (the one the body model is built in): where targets, given in the world, go."""
    m = np.array(armature_object.matrix_world if matrix is None else matrix, dtype=float)
    return core_frame(armature_object) @ np.linalg.inv(m)


def core_to_world(armature_object, matrix=None) -> np.ndarray:
    """(4, 4) the armature's core world -> Blender world (the inverse of :func:`world_to_core`)."""
    return np.linalg.inv(world_to_core(armature_object, matrix))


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


def reaching_ik(constraint, armature_object) -> bool:
    """Whether ``constraint`` (of the original or the evaluated rig) is an active IK whose tail reaches
    for a bone of ``armature_object``."""
    c = constraint
    return (c.type == 'IK' and not c.mute and c.influence > 0 and c.use_tail and bool(c.subtarget)
            and c.target is not None and c.target.original == armature_object)


def followed_bone(armature_object, pb) -> str | None:
    """The bone whose whole pose ``pb`` takes: the target of its first active constraint from a bone of
    this armature that replaces its pose at full influence, if any. In world or armature space, from
    the target's head: a Copy Transforms, a Copy Location and a Copy Rotation of every axis from the
    same bone, or a Copy Rotation of every axis alone where ``pb``'s parent chain already puts its head
    on the target's (:func:`_head_follows`). In local space: a Copy Transforms where ``pb`` rests as
    the target does under a parent that follows the target's (the local transform copied is then the
    whole pose). An Armature constraint with one bone of this armature at full weight, on a bone
    without a parent resting as that bone does (a flattened export skeleton bound to its controls)."""
    location, rotation = set(), set()
    for c in pb.constraints:
        if c.type == 'ARMATURE' and c.enabled and c.influence >= 1.0 - 1e-6 and len(c.targets) == 1:
            t = c.targets[0]
            if (t.target == armature_object and t.subtarget in armature_object.pose.bones and t.weight >= 1.0 - 1e-6
                    and pb.parent is None and not (c.use_bone_envelopes or c.use_current_location)
                    and _rests_alike(pb, armature_object.pose.bones[t.subtarget])):
                return t.subtarget
            continue
        if (not c.enabled or c.influence < 1.0 - 1e-6 or getattr(c, "target", None) != armature_object
                or c.subtarget not in armature_object.pose.bones or getattr(c, "head_tail", 0.0) != 0.0):
            continue
        target = armature_object.pose.bones[c.subtarget]
        if {c.owner_space, c.target_space} == {'LOCAL'}:
            if (c.type == 'COPY_TRANSFORMS' and c.mix_mode == 'REPLACE' and _parent_follows(armature_object, pb, target)
                    and _rests_alike(pb, target)):
                return c.subtarget
            continue
        if {c.owner_space, c.target_space} - {'WORLD', 'POSE'}:
            continue
        if c.type == 'COPY_TRANSFORMS' and c.mix_mode == 'REPLACE':
            return c.subtarget
        every_axis = c.type in ('COPY_LOCATION', 'COPY_ROTATION') and c.use_x and c.use_y and c.use_z and not (
            c.invert_x or c.invert_y or c.invert_z)
        if every_axis and c.type == 'COPY_LOCATION' and not c.use_offset:
            location.add(c.subtarget)
        elif every_axis and c.type == 'COPY_ROTATION' and c.mix_mode == 'REPLACE':
            if _head_follows(armature_object, pb, target):
                return c.subtarget
            rotation.add(c.subtarget)
        if location & rotation:
            return next(iter(location & rotation))
    return None


def _rest_tolerance(bone) -> float:
    """Two rests are alike to 1e-5 of the bone's length or its distance from the origin (armature
    units; Blender keeps bones in float32)."""
    return 1e-5 * max(bone.length, float(np.abs(np.array(bone.head_local)).max()), 1e-9)


def _rests_alike(pb, other) -> bool:
    """Whether two pose bones have the same rest matrix (armature space, :func:`_rest_tolerance`)."""
    return bool(np.allclose(np.array(pb.bone.matrix_local), np.array(other.bone.matrix_local),
                            atol=_rest_tolerance(pb.bone)))


def _parent_follows(armature_object, pb, target) -> bool:
    """Whether ``pb``'s parent poses it as ``target``'s parent poses ``target``: the same parent (or
    none for both), or one that follows it (:func:`followed_bone`), inherited alike."""
    b, t = pb.bone, target.bone
    if (b.use_inherit_rotation, b.inherit_scale, b.use_local_location) != (
            t.use_inherit_rotation, t.inherit_scale, t.use_local_location):
        return False
    parent, other = pb.parent, target.parent
    return parent == other or (parent is not None and other is not None
                               and followed_bone(armature_object, parent) == other.name)


def _head_follows(armature_object, pb, target) -> bool:
    """Whether ``pb``'s head is wherever ``target``'s is, by the bone hierarchy alone: both have a
    parent, ``pb``'s poses it as ``target``'s poses the target (:func:`_parent_follows`), and at rest
    the two heads sit alike in their parents' rest frames (DataPose keys ``pb``'s location at rest)."""
    if pb.parent is None or target.parent is None or not _parent_follows(armature_object, pb, target):
        return False

    def offset(b):
        return np.linalg.inv(np.array(b.parent.bone.matrix_local)) @ np.append(np.array(b.bone.head_local), 1.0)
    return bool(np.allclose(offset(pb), offset(target), atol=_rest_tolerance(pb.bone)))


def _carried_by_ik(armature_object, kept: set[str], step: float) -> dict:
    """Bones an IK chain carries on from its tip though the bone hierarchy does not: for each active
    IK whose tail reaches for a bone of the same armature, the deepest deforming bone at or below
    that target whose rest head sits at the chain's tip (a hand-made leg's ``foot.L`` parented to its
    ``foot_ik.L`` control, or the target itself) -> the IK's owner (data bone), when both are kept
    and the owner is not below it. The skeleton then continues the limb through it, as the IK makes
    the rig do whenever it reaches (the bake places the target there, ``controls.place_ik``)."""
    pose = getattr(armature_object, "pose", None)
    bones = armature_object.data.bones
    out = {}
    for pb in pose.bones if pose is not None else ():
        for c in pb.constraints:
            if not reaching_ik(c, armature_object) or c.subtarget not in bones or pb.name not in kept:
                continue
            owner, tip = bones[pb.name], np.array(bones[pb.name].tail_local)
            target = bones[c.subtarget]
            at_tip = [b for b in (target, *target.children_recursive)
                      if b.use_deform and b.name in kept and np.linalg.norm(np.array(b.head_local) - tip) <= step
                      and b != owner and not _is_descendant(owner, b)]
            if at_tip:  # the deepest: a control left deforming at the ankle carries the foot, not the reverse
                b = max(at_tip, key=lambda b: len(b.parent_recursive))
                if b.parent != owner:
                    out.setdefault(b.name, owner)
    return out


def followed_chain(armature_object, name: str) -> list[str]:
    """The bones bone ``name`` follows (:func:`followed_bone`), through others, nearest first; a loop
    ends it."""
    chain, pb = [], armature_object.pose.bones[name]
    while (f := followed_bone(armature_object, pb)) is not None and f != name and f not in chain:
        chain.append(f)
        pb = armature_object.pose.bones[f]
    return chain


def _following_controls(armature_object, kept: set[str]) -> dict:
    """On a plain rig, the parents a flattened deforming skeleton takes from the control skeleton it
    follows (:func:`followed_bone`): kept bone -> the kept bone that follows the nearest ancestor of a
    bone it follows (itself or through others), when that is below the bone's own kept parent (or it
    has none) and not below the bone itself (an export rig's ``forearm.L``, parented to ``root`` and
    copying ``c_forearm.L``, -> ``upper_arm.L``, which copies ``c_upper_arm.L``)."""
    if body_bones(armature_object) is not None:
        return {}  # a generated rig's ORG chain is its body (``body_bones``)
    bones = armature_object.data.bones
    chains, follower = {}, {}
    for name in (b.name for b in bones if b.name in kept):  # in the armature's order: the first follower wins
        chains[name] = chain = followed_chain(armature_object, name)
        for f in chain:
            follower.setdefault(f, name)
    out = {}
    for name, chain in chains.items():
        b = bones[name]
        own = b.parent
        while own is not None and own.name not in kept:
            own = own.parent
        for f in chain:
            a = bones[f].parent
            while a is not None and follower.get(a.name) in (None, name):
                a = a.parent
            if a is None:
                continue
            p = bones[follower[a.name]]
            if p != own and (own is None or _is_descendant(p, own)) and not _is_descendant(p, b):
                out[name] = p
            break
    return out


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
    through other bones), else none. A bone an IK chain carries on from its
    tip (:func:`_carried_by_ik`: a foot parented to its IK control) has that
    chain's last bone as its parent, and a bone of a flattened skeleton that
    follows a control skeleton the parent that skeleton gives it
    (:func:`_following_controls`). A kept bone with no kept descendants
    counts as a leaf (gets an end site).

    Returns:
        The Skeleton; joint names equal bone names (plus ``<leaf>_End``).
    """
    arm = getattr(armature_object, "data", None)
    if arm is None or not hasattr(arm, "bones"):
        raise TypeError(f"{getattr(armature_object, 'name', armature_object)!r} is not an armature object")
    if not len(arm.bones):
        raise DataPoseError(f"{armature_object.name}: the armature has no bones (add a skeleton in Edit Mode, "
                            "or pick the armature of the character)")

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

    carried = _carried_by_ik(armature_object, kept, step)
    following = _following_controls(armature_object, kept)

    def kept_parent(b):
        if b.name in carried:
            return carried[b.name]
        if b.name in following:
            return following[b.name]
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

    lost = sorted(kept - set(names))
    if lost:  # parents taken from IK chains or followed controls closed a loop
        raise ValueError(f"armature {armature_object.name!r}: bones {', '.join(lost)} form a loop of parents "
                         "(through the IK chains or the controls they follow)")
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
