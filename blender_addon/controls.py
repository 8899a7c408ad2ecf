"""Posing a rig through the controls the animator keys, and measuring what its deforming bones do.

Contract: reads the rig and sets pose-bone matrices (the caller keys them);
never edits bones, constraints or drivers.

Plain rigs are keyed on the body model's own bones (``convert.bake_action``
writes them exactly). A Rigify-generated rig is not: its body model is the
``ORG-`` chain (``armature.body_bones``), which constraints make follow the
controls, and its mesh follows the ``DEF-`` bones, which copy the ORG bones.
So each model bone gets a *control*: the first bone that is not machinery
(``ORG-``/``MCH-``/``DEF-``) reached from it by following its first Copy
Transforms target, else its parent (Rigify: ``upper_arm_fk.L`` for
``ORG-upper_arm.L``, ``shoulder.L``, ``head``, the spine's ``tweak_spine*``),
and the root translation goes to ``torso``. Above those, a control's nearest
FK control that poses no model bone yet (``spine_fk*`` above the tweaks,
``neck``) takes the model bone whose head it shares, so the spine is carried
by its FK controls and the tweaks keep only what those cannot do (Rigify's
pelvis and ``tweak_spine.002`` under its pivot). The controls are then posed by a
fixpoint in world space, parents first (in groups of controls that do not
move one another, :func:`posing_order`): each control is moved by the
rigid change that takes its model bone's evaluated matrix onto the wanted
one, the rig re-evaluated before a control whose move cannot be foretold from
the moves set so far (a control carried rigidly by another takes its
carrier's move: :func:`_rigid_carrier`), and again, until every model
bone is within ``tolerance`` or as close as Blender's float32 pose matrices can say
(``_float32_floor``: one round usually gets there, and further rounds only
shuffle the last bits). The FK/IK switches (``IK_FK`` custom properties) are
set to FK.

So the animator can switch back to IK, the IK controls are placed at the
result too (:func:`place_ik`). Each active IK constraint (tail reaching for a
bone of the same armature) whose owner is a model bone or copied by one is a
chain (Rigify: ``MCH-forearm_ik.L`` reaching for ``MCH-upper_arm_ik_target.L``,
copied by ``ORG-forearm.L``; a hand-made rig: ``forearm.L`` itself reaching
for ``hand_ik.L``). Its end is the model bone at the owner's tail (``ORG-hand.L``,
``hand.L``), or the owner itself where the model continues nothing (an IK on
``hand.L``, its tail reaching for ``hand_ik.L``). The target's control (the highest non-machinery bone at or above
the target that moves nothing else: no model bone, no other chain's handle;
``hand_ik.L``, ``foot_ik.L``) is moved rigidly so the target keeps its rest
relation to the end bone's FK matrix, then the chain's swivel handle (the pole,
``upper_arm_ik_target.L``, or without a pole the chain's root when it is a
control, ``upper_arm_ik.L``) is turned about the root-to-target axis until the
IK chain's bend lands on the FK one. The bones between the target and its
control (the foot roll's) are keyed at rest.

A plain rig (no generated control rig) keys its model bones, as the model
poses them, but for those that take their whole pose from another bone
(:func:`armature.followed_bone`: a deforming skeleton made to copy a control skeleton,
Auto-Rig Pro's or an export rig's): their controls are found and posed as a
generated rig's, following those constraints to the first bone that copies
no other. It has IK controls only when IK chains pull on its bones: their
targets and poles are placed as above (otherwise the IK would pull each hand
or foot to wherever the user left its target). A chain without a pole whose
root is a model bone has nothing to turn: its IK starts from the FK pose,
which already reaches the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.config import ADDON
from ..core.model import BodyModel
from ..core.rotations import from_rotvec, swing_twist
from .armature import (
    ORG_PREFIX,
    SWITCH,
    SWITCH_FK,
    _rotation_part,
    body_bones,
    core_frame,
    followed_bone,
    followed_chain,
    reaching_ik,
)
from .convert import (
    TRANSFORMS,
    above_matrix,
    animated_paths,
    body_matrix,
    bone_path,
    carrying_bone,
    constraint_acts,
    constraint_name,
    deformation_paused,
    disabled_objects,
    driven_bones,
    enabled_while_read,
    influence_path,
    model_bone_matrices,
    moving_bones,
    own_carrier,
    path_bone,
    path_property,
    pose_channels,
    translation_bone,
)

#: prefixes of a generated rig's machinery bones (never keyed by the animator)
MACHINERY = ("ORG-", "MCH-", "DEF-")
#: Rigify's master control of the body (carries the root translation)
ROOT_CONTROL = "torso"


@dataclass(frozen=True)
class IkChain:
    """An IK limb of a generated rig, by bone name (Rigify's left arm in the examples)."""

    end: str        # model bone at the owner's tail, where the chain ends (ORG-hand.L)
    middle: str     # model bone where the chain bends: ``owner`` or copying it (ORG-forearm.L)
    target: str     # the IK constraint's target (MCH-upper_arm_ik_target.L)
    owner: str      # the IK constraint's owner: its head is the IK chain's bend (MCH-forearm_ik.L)
    root: str       # the IK chain's first bone (upper_arm_ik.L)
    root_model: str | None  # the model bone that is or copies ``root`` (ORG-upper_arm.L), if any
    control: str    # the control carrying ``target`` (hand_ik.L), or ``target`` itself
    swivel: str | None  # the pole (upper_arm_ik_target.L), ``root`` without a pole, None if ``root`` is keyed
    between: tuple[str, ...]  # bones between ``target`` and ``control``, keyed at rest (foot roll)
    rotation: bool = False  # the IK turns ``owner`` to the target's orientation too (its Rotation option)


@dataclass(frozen=True)
class Controls:
    """Model bone -> the control posing it, parents first; the root control, the switches, the IK chains.
    A plain rig's model bones that follow no other bone are keyed themselves (``own``)."""

    pairs: tuple[tuple[str, str], ...]
    root: tuple[str, str] | None          # (model translation bone, control carrying the root translation)
    switches: tuple[str, ...]             # pose bones whose ``IK_FK`` is keyed to FK
    ik: tuple[IkChain, ...] = ()
    own: tuple[str, ...] = ()      # model bones keyed with their own channels (``convert.pose_channels``)
    carried: tuple[str, ...] = ()  # of ``own``: armature parent is not the model parent (an IK control)

    @property
    def bones(self) -> list[str]:
        """Every control posed for FK, once, parents first."""
        names = ([self.root[1]] if self.root else []) + [c for _, c in self.pairs]
        return list(dict.fromkeys(names))

    @property
    def ik_bones(self) -> list[str]:
        """The IK controls and swivel handles placed at the result."""
        return list(dict.fromkeys(b for c in self.ik for b in (c.control, c.swivel) if b is not None))


def _is_machinery(name: str) -> bool:
    return name.startswith(MACHINERY)


def _control_of(armature_object, bone: str, *, generated: bool) -> str | None:
    """The control posing model ``bone``: from it, follow each bone's :func:`armature.followed_bone` bone, and on a
    ``generated`` rig a machinery bone's parent when it follows none, up to the first bone that is
    neither machinery (generated rigs) nor following another bone (plain rigs). None if that ends
    nowhere (a cycle, or machinery without a parent)."""
    def passed(pb) -> bool:
        return _is_machinery(pb.name) if generated else followed_bone(armature_object, pb) is not None

    pb, seen = armature_object.pose.bones[bone], set()
    while pb is not None and passed(pb) and pb.name not in seen:
        seen.add(pb.name)
        followed = followed_bone(armature_object, pb)
        pb = armature_object.pose.bones[followed] if followed else pb.parent
    return None if pb is None or passed(pb) else pb.name


def _upstream(depsgraph, armature_object, bones) -> set[str]:
    """The non-machinery bones of :func:`moving_bones`."""
    return {n for n in moving_bones(armature_object, bones, depsgraph) if not _is_machinery(n)}


def _depth(armature_object, bone: str) -> int:
    b, d = armature_object.data.bones[bone], 0
    while b.parent is not None:
        b, d = b.parent, d + 1
    return d


def _ik_chains(depsgraph, armature_object, model: BodyModel, model_bones) -> tuple[IkChain, ...]:
    """The IK limbs (see the module docstring) among the active IK constraints of the evaluated rig;
    ``model_bones``: the bones the body model is built from that the bake poses. A chain's end is the
    model bone the model's skeleton continues the chain with, at its tip (on a plain rig it may be
    the IK's target itself, or a bone under the target: ``armature._carried_by_ik``)."""
    ev = armature_object.evaluated_get(depsgraph)
    sk = model.skeleton
    bones, rest = armature_object.pose.bones, armature_object.data.bones
    model_bones = set(model_bones)
    # a bone -> the model bone that is it, copies it (a Copy Transforms at any influence: Rigify's ORG
    # bones copy their IK chain as much as the switch says) or follows it (``followed_bone``, through others)
    copied_by = {name: name for name in model_bones}
    for name in sorted(model_bones):
        for c in bones[name].constraints:
            if c.type == 'COPY_TRANSFORMS' and c.subtarget:
                copied_by.setdefault(c.subtarget, name)
        for f in followed_chain(armature_object, name):
            copied_by.setdefault(f, name)
    found = []
    for pb in ev.pose.bones:
        for c in pb.constraints:
            if not reaching_ik(c, armature_object):
                continue
            middle = copied_by.get(pb.name)
            if middle is None:
                continue
            tip, reach = np.array(rest[middle].tail_local), 1e-3 * max(rest[middle].length, 1e-9)
            ends = [(np.linalg.norm(np.array(rest[m].head_local) - tip), m) for m in model_bones
                    if sk.parents[sk.index(m)] == sk.index(middle)] or [(0.0, middle)]  # the limb's last bone
            root = bones[pb.name]
            for _ in range(max(c.chain_count, 2) - 1):
                root = root.parent if root.parent is not None else root
            pole = c.pole_subtarget if c.pole_target is not None and c.pole_subtarget else None
            if (not ends or min(ends)[0] > reach or (pole is not None and pole in model_bones)
                    or (c.subtarget in model_bones and c.subtarget != min(ends)[1])):
                continue
            found.append((c, pb.name, min(ends)[1], middle, root.name, pole))
    chains = []
    for c, owner, end, middle, root, pole in found:
        others = {h for o, *_, p in found if o.subtarget != c.subtarget for h in (o.subtarget, p) if h is not None}
        above_others = {a.name for o in others for a in rest[o].parent_recursive}  # b carries one of them
        run, b = ([c.subtarget], None) if c.subtarget == end else ([], bones[c.subtarget])  # the end itself
        while (b is not None and (not run or not _is_machinery(b.name)) and b.name not in model_bones
               and b.name not in above_others):
            if not _is_machinery(b.name):
                run.append(b.name)
            b = b.parent
        swivel = pole if pole is not None else (None if root in model_bones else root)
        if not run or (swivel is not None and _is_machinery(swivel)):
            continue
        chains.append(IkChain(end, middle, c.subtarget, owner, root, copied_by.get(root), run[-1], swivel,
                              tuple(run[:-1]), c.use_rotation))
    return tuple(chains)


def _carriers(armature_object, pairs) -> list[tuple[str, str]]:
    """The FK controls above the found ones, as (model bone, carrier) pairs: a control's nearest
    non-machinery ancestor that no model bone has as its control (Rigify: ``spine_fk*`` above the
    spine's tweaks, ``neck`` above ``tweak_spine.004``), for the model bone whose rest head it shares.
    Posed first, they carry the pose, and the controls under them only what they cannot (the
    fixpoint of the module docstring takes both)."""
    bones, taken = armature_object.pose.bones, {c for _, c in pairs}
    carried: dict[str, list[str]] = {}
    for model_bone, control in pairs:
        b = bones[control].parent
        while b is not None and _is_machinery(b.name):
            b = b.parent
        if b is not None and b.parent is not None and b.name not in taken and b.name != ROOT_CONTROL:
            carried.setdefault(b.name, []).append(model_bone)
    out = []
    for carrier, models in carried.items():
        rest = armature_object.data.bones
        head = np.array(rest[carrier].head_local)
        distance, model_bone = min((np.linalg.norm(np.array(rest[m].head_local) - head), m) for m in models)
        if distance <= 1e-3 * max(rest[carrier].length, 1e-9):
            out.append((model_bone, carrier))
    return out


def find_controls(armature_object, model: BodyModel, depsgraph=None) -> Controls | None:
    """The controls of a generated rig's model bones. With ``depsgraph``, also its IK chains
    (:func:`_ik_chains`, as evaluated there). A plain rig's model bones are keyed themselves
    (``own``), but for those that follow another bone (:func:`armature.followed_bone`: a deforming skeleton made to
    copy a control skeleton), whose controls are found as a generated rig's; None when it has neither
    those nor IK chains (or no IK chains without ``depsgraph``).

    Raises ValueError naming a model bone no control poses.
    """
    sk, bones = model.skeleton, armature_object.pose.bones
    generated = body_bones(armature_object) is not None
    if generated:
        candidates = [n for n in driven_bones(model) if n.startswith(ORG_PREFIX)]
    else:  # a plain rig: the model bones that follow another bone (a control skeleton's) have controls
        candidates = [n for n in driven_bones(model) if followed_bone(armature_object, bones[n]) is not None]
    pairs, missing = [], []
    for name in candidates:
        control = _control_of(armature_object, name, generated=generated)
        if control is None:
            missing.append(name)
        else:
            pairs.append((name, control))
    if missing:
        raise ValueError(f"{armature_object.name}: no control poses {', '.join(missing)} (its constraints"
                         + (" and parents lead only to ORG-/MCH-/DEF- bones)" if generated
                            else " copy bones that copy one another in a cycle)"))
    pairs += _carriers(armature_object, pairs)
    pairs.sort(key=lambda p: _depth(armature_object, p[1]))
    own, carried = (), ()
    if generated:
        pelvis = sk.names[model.translation_joint]
        root = (pelvis, ROOT_CONTROL) if ROOT_CONTROL in bones else None
        switches = tuple(pb.name for pb in bones if SWITCH in pb)
    else:
        root, switches = None, ()
        taken = {b for pair in pairs for b in pair}  # a model bone another follows is posed as its control
        own = tuple(n for n in driven_bones(model) if n not in taken)
        rest = armature_object.data.bones
        carried = tuple(b for b in own if (rest[b].parent.name if rest[b].parent else None)
                        != (sk.names[sk.parents[sk.index(b)]] if sk.parents[sk.index(b)] >= 0 else None))
    ik = () if depsgraph is None else _ik_chains(depsgraph, armature_object, model,
                                                 [m for m, _ in pairs] + list(own))
    if not generated and not (ik or pairs):
        return None
    return Controls(tuple(pairs), root, switches, ik, own=own, carried=carried)


def rest_controls(depsgraph, armature_object, controls: Controls) -> list[str]:
    """The other controls that move the model bones (Rigify: ``hips``, ``chest``, ``spine_fk*``), with
    the switches on FK: keyed at rest, so neither the user's keys on them nor their current pose
    move the baked body."""
    posed = set(controls.bones) | set(controls.ik_bones) | set(controls.own)
    between = {b for c in controls.ik for b in c.between}
    return sorted((_upstream(depsgraph, armature_object, [m for m, _ in controls.pairs]) | between)
                  - posed - set(controls.switches))




def root_motion(depsgraph, armature_object, controls: Controls, at_rest, fcurves) -> dict[str, list]:
    """On a generated rig, the controls keyed at rest (:func:`rest_controls`) that move every posed
    control (``convert.moving_bones``: Rigify's ``root``, through parents and the parent switches'
    constraints) and that ``fcurves`` (the user's action's) animate -> those F-curves. Their
    animation is root motion: kept as the user keyed it, the controls posed under it (armature
    space, where the body model is). A control keyed off unit scale is not (the model's bone lengths
    are fixed): keyed at rest as before."""
    posed = [*controls.bones, *controls.ik_bones]
    if body_bones(armature_object) is None or not posed:
        return {}
    above = set(at_rest).intersection(*(moving_bones(armature_object, [c], depsgraph) for c in posed))
    out: dict[str, list] = {}
    for fc in fcurves:
        hit = path_bone(fc.data_path)
        if hit is not None and hit[0] in above and hit[1] in TRANSFORMS:
            out.setdefault(hit[0], []).append(fc)
    scaled = {b for b, fcs in out.items() for fc in fcs if path_bone(fc.data_path)[1] == "scale"
              and any(abs(k.co[1] - 1.0) > 1e-9 for k in fc.keyframe_points)}
    return {b: fcs for b, fcs in out.items() if b not in scaled}


def keyed_properties(armature_object, fcurves, controls: Controls) -> list[tuple[str, str, object]]:
    """``(bone, property, F-curve)`` of the pose bones' number properties ``fcurves`` (the user's
    action's) animate, but the IK/FK switches the bake keys: Rigify's ``FK_limb_follow``,
    ``head_follow`` and the like, which move the controls' parents. The controls are posed under
    their value at each pose's frame (held at the current frame's, a keyed follow left keyframes
    98-445 mm off their targets). Channels of a bone or property that no longer exists, and of
    properties that are not numbers (or arrays of numbers), are left out."""
    out = []
    for fc in fcurves:
        hit, prop = path_bone(fc.data_path), path_property(fc.data_path)
        own = hit is not None and prop is not None and path_bone(prop[0]) == (hit[0], "")  # the bone's own
        bone = armature_object.pose.bones.get(hit[0]) if own else None
        key = prop[1] if bone is not None else None
        if key is None or key not in bone or (key == SWITCH and hit[0] in controls.switches):
            continue
        value = bone[key]
        if isinstance(value, (int, float)) or (hasattr(value, "__len__") and 0 <= fc.array_index < len(value)
                                               and all(isinstance(v, (int, float)) for v in value)):
            out.append((hit[0], key, fc))
    return out


def _held_properties(bones, properties) -> dict:
    """(bone, property) -> a copy of its value now, for ``keyed_properties``' channels."""
    return {(b, k): (bones[b][k] if isinstance(bones[b][k], (int, float)) else list(bones[b][k]))
            for b, k, _ in properties}


def _set_properties(bones, properties, held: dict, frame: float) -> None:
    """``keyed_properties``' channels set to their F-curves' values at ``frame`` (each of its type)."""
    for b, k, fc in properties:
        kind = type(held[b, k]) if not isinstance(held[b, k], list) else type(held[b, k][fc.array_index])
        value = kind(round(fc.evaluate(frame)) if kind in (int, bool) else fc.evaluate(frame))
        if isinstance(held[b, k], list):
            bones[b][k][fc.array_index] = value
        else:
            bones[b][k] = value


def _pose_from(armature_object, fcurves, frame: float) -> None:
    """Set the channels ``fcurves`` animate to their values at ``frame``."""
    for fc in fcurves:
        bone, attr = path_bone(fc.data_path)
        getattr(armature_object.pose.bones[bone], attr)[fc.array_index] = fc.evaluate(frame)


def _float32_floor(points) -> float:
    """The smallest distance (armature units) worth asking of Blender's float32 pose matrices at
    ``points``: 16 float32 epsilons of their largest coordinate (a difference of two rounded heads, each
    through a chain of float32 products; measured: a Rigify metarig's fixpoint stalls at 1.2–3.9e-7 m,
    this floor is 3.8e-6 m there)."""
    extent = max((float(np.abs(p).max()) for p in points), default=1.0)
    return 16.0 * float(np.finfo(np.float32).eps) * max(extent, 1.0)


#: constraints that leave a bone where its parent's rigid move takes it (:func:`_rigid_carrier`)
_SCALE_ONLY = ('COPY_SCALE', 'LIMIT_SCALE')


@dataclass(frozen=True)
class PosingOrder:
    """The controls' posing order (:func:`posing_order`) and what moves each control."""

    groups: tuple[tuple[tuple[str, str, bool], ...], ...]  # (model bone, control, translation only), by group
    moved_by: dict[str, frozenset[str]]  # control -> the posed controls that move it (ancestors, constraint targets)
    carrier: dict[str, str | None]       # control -> the posed control whose rigid move it takes whole, if any


def _rigid_follow(pb) -> str | None:
    """The bone of this armature ``pb`` takes its whole pose from so that it moves as that bone moves: a
    Copy Transforms (replace) in world or armature space from the target's head, or an Armature constraint
    with that one bone on a bone without a parent, at full influence; every other constraint acting on
    ``pb`` scales only (:data:`_SCALE_ONLY`). None otherwise. ``pb``: a bone of the evaluated armature."""
    acting = [c for c in pb.constraints if not c.mute and c.influence > 0 and c.type not in _SCALE_ONLY]
    if len(acting) != 1 or acting[0].influence < 1.0 - 1e-6:
        return None
    c = acting[0]
    if c.type == 'ARMATURE':
        t = c.targets[0] if len(c.targets) == 1 else None
        ok = (t is not None and t.target is not None and t.weight >= 1.0 - 1e-6 and pb.parent is None
              and not (c.use_bone_envelopes or c.use_current_location))
        target, bone = (t.target, t.subtarget) if ok else (None, "")
    elif (c.type == 'COPY_TRANSFORMS' and c.mix_mode == 'REPLACE' and c.head_tail == 0.0
          and {c.owner_space, c.target_space} <= {'WORLD', 'POSE'}):
        target, bone = c.target, c.subtarget
    else:
        return None
    return bone if target is not None and target.original == pb.id_data.original and bone in pb.id_data.pose.bones else None


def _rigid_carrier(rig, control: str, posed, still) -> str | None:
    """The nearest posed control that carries ``control`` rigidly, so a rigid move of that control
    moves ``control`` by the same move, as the rig will evaluate it: up from ``control``, each bone
    inherits its parent's rotation and is ``still`` (moved by nothing but its parent), or takes its
    whole pose from another bone (:func:`_rigid_follow`), and so on up to a posed control that is
    ``still`` itself (one with constraints of its own does not land where it is set). ``control`` is
    ``still`` too. None where there is none (a hinge, another constraint, a driver, no posed control
    above). ``rig``: the armature evaluated (the constraints' influences as the switches set them)."""
    pb = rig.pose.bones[control]
    if not still(pb):
        return None
    seen = set()
    while pb.name not in seen:  # a cycle through constraints carries nothing
        seen.add(pb.name)
        if not pb.bone.use_inherit_rotation or pb.parent is None:
            return None
        pb = pb.parent
        while pb.name not in posed and pb.name not in seen:
            if still(pb):
                break  # moves with its own parent
            followed = _rigid_follow(pb)
            if followed is None:
                return None
            seen.add(pb.name)
            pb = rig.pose.bones[followed]
        if pb.name in posed:
            return pb.name if still(pb) else None
    return None


def posing_order(depsgraph, armature_object, controls: Controls) -> PosingOrder:
    """The controls as ``(model bone, control, translation only)``, in groups posed one after another:
    a control comes in the group after the last one holding a control that moves it (its ancestors
    and the targets of their constraints, :func:`moving_bones`), so each group is set at once
    (Rigify's human: 8 groups for its 13 levels of parenting). A control carried rigidly by a posed
    control (:func:`_rigid_carrier`) is set in the same rig evaluation as its carrier, its move
    foretold from the carrier's; the rig is evaluated before a control that is not, once a control
    that moves it has moved."""
    entries = ([(*controls.root, True)] if controls.root else []) + [(m, c, False) for m, c in controls.pairs]
    posed = {c for _, c, _ in entries}
    moved_by = {c: frozenset((set(moving_bones(armature_object, [c], depsgraph)) & posed) - {c}) for c in posed}
    group: dict[str, int] = {}

    def group_of(control: str, path: frozenset = frozenset()) -> int:
        if control not in group:  # a cycle through constraints is cut where it closes
            group[control] = 1 + max((group_of(c, path | {control}) for c in moved_by[control] if c not in path),
                                     default=-1)
        return group[control]

    groups: dict[int, list] = {}
    for entry in entries:
        groups.setdefault(group_of(entry[1]), []).append(entry)
    rig, acts = armature_object.evaluated_get(depsgraph), constraint_acts(armature_object)
    adt = armature_object.animation_data
    driven = {hit[0] for d in (adt.drivers if adt else ()) if (hit := path_bone(d.data_path)) and hit[1] in TRANSFORMS}
    originals = armature_object.pose.bones

    def still(pb) -> bool:  # moved by its parent alone: no constraint acting but scale ones (now or at
        # some frame: a keyed switch), no driver on its transform
        return pb.name not in driven and not any(
            c.type not in _SCALE_ONLY and (not c.mute and c.influence > 0 or acts(pb.name, o))
            for c, o in zip(pb.constraints, originals[pb.name].constraints, strict=True))

    return PosingOrder(groups=tuple(tuple(groups[g]) for g in sorted(groups)), moved_by=moved_by,
                       carrier={c: _rigid_carrier(rig, c, posed, still) for c in posed})


def pose_controls(view_layer, armature_object, controls: Controls, wanted: dict[str, np.ndarray], *,
                  order: PosingOrder | None = None, tolerance: float = ADDON.fit_tolerance,
                  max_rounds: int = ADDON.max_rounds, up: np.ndarray) -> float:
    """Pose the controls so the model bones take their ``wanted`` armature-space matrices (the
    fixpoint of the module docstring, group by group of ``order``: :func:`posing_order`, found here
    when not given, each round one rig evaluation and one more before each control not carried
    rigidly that a control moved since the last moves); returns the largest remaining head distance (armature units).
    It stops once within ``tolerance`` or the float32 floor (``_float32_floor``), whichever is larger.

    The root control (``torso``) carries the root translation and the body's heading: its rest
    turned about the vertical (``up``, armature space: the model's, from :func:`armature.core_frame`)
    as the model's root bone turns about it from its rest (the twist of that turn about the vertical). The
    controls below it take the rest of the pose: the pelvis's tilt, the spine's bend. Were the
    heading on the spine's FK controls instead, Rigify's torso pivot (a Copy Transforms at half
    influence between them) flips whenever the heading crosses a half turn from the rest, and
    the in-betweens with it (a 177° flip of ``DEF-spine.002`` on a walk facing 170° away).
    """

    bones = armature_object.pose.bones
    for name in controls.switches:
        bones[name][SWITCH] = SWITCH_FK
    view_layer.update()
    order = posing_order(view_layer.depsgraph, armature_object, controls) if order is None else order
    tolerance = max(tolerance, _float32_floor(w[:3, 3] for w in wanted.values()))

    def remaining() -> float:
        return max(np.linalg.norm(np.array(bones[m].matrix.translation) - wanted[m][:3, 3]) for m, _ in controls.pairs)

    headed = {}  # the root control's wanted rotation: its rest turned by the body's heading
    if controls.root:
        model_bone, control = controls.root
        rest = armature_object.data.bones
        headed[control] = _heading_turn(wanted[model_bone][:3, :3]
                                        @ np.array(rest[model_bone].matrix_local, dtype=float)[:3, :3].T, up) \
            @ np.array(rest[control].matrix_local, dtype=float)[:3, :3]

    def turned(control: str, current: np.ndarray) -> bool:  # the root control not yet at its heading
        return np.abs(headed[control] - current[:3, :3] / np.linalg.norm(current[:3, :3], axis=0)).max() > 1e-7

    residual = remaining()  # controls started from this pose's earlier result may need no round
    if residual <= tolerance and not any(turned(c, np.array(bones[c].matrix, dtype=float)) for c in headed):
        return float(residual)
    for _ in range(max_rounds):
        moved: dict[str, np.ndarray] = {}  # control -> its armature-space move since the rig was last evaluated
        for group in order.groups:
            for model_bone, control, translate_only in group:
                carrier = order.carrier[control]
                if carrier is None and moved.keys() & order.moved_by[control]:
                    view_layer.update()  # its move cannot be foretold: the rig as the moves so far leave it
                    moved.clear()
                carry = moved.get(carrier) if carrier is not None else None
                actual = np.array(bones[model_bone].matrix, dtype=float)
                current = np.array(bones[control].matrix, dtype=float)
                if carry is not None:  # where the carrier's move takes them (the model bone follows its control)
                    actual, current = carry @ actual, carry @ current
                    moved[control] = carry
                if (np.linalg.norm(actual[:3, 3] - wanted[model_bone][:3, 3]) <= tolerance
                        and not (turned(control, current) if translate_only
                                 else np.abs(actual[:3, :3] - wanted[model_bone][:3, :3]).max() > 1e-7)):
                    continue  # already there
                if not np.isfinite(actual).all() or abs(np.linalg.det(actual[:3, :3])) < 1e-12:
                    continue  # the rig's constraints collapse the bone: no control pose can say where it goes
                if translate_only:  # the root: turned to the heading about its head (its scale kept), then
                    new = current.copy()  # moved so its model bone lands (exact when what it carries is rigid)
                    new[:3, :3] = headed[control] * np.linalg.norm(current[:3, :3], axis=0)
                    turn = new[:3, :3] @ np.linalg.inv(current[:3, :3])
                    new[:3, 3] = wanted[model_bone][:3, 3] - turn @ (actual[:3, 3] - current[:3, 3])
                else:
                    new = wanted[model_bone] @ np.linalg.inv(actual) @ current
                # Blender sets a bone's basis against its parent as last evaluated: under a carrier not yet
                # evaluated, the matrix its move undoes
                _set_matrix(armature_object, control, new if carry is None else np.linalg.inv(carry) @ new)
                moved[control] = new @ np.linalg.inv(current) @ (np.eye(4) if carry is None else carry)
        if moved:
            view_layer.update()
        residual = remaining()
        if residual <= tolerance:
            break
    return float(residual)


def _turn_about(axis_point: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """(4, 4) rotation by ``angle`` (radians) about the line through ``axis_point`` along unit ``axis``."""
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(axis * angle).as_matrix()
    m[:3, 3] = axis_point - m[:3, :3] @ axis_point
    return m


def place_ik(view_layer, armature_object, chains, fk: dict[str, np.ndarray], *,
             tolerance: float = ADDON.ik_tolerance, max_rounds: int = ADDON.max_rounds) -> float:
    """Place each chain's IK control and swivel handle so the IK chain takes the FK pose ``fk`` (model
    bone -> armature-space (4, 4) matrix, ``convert.model_bone_matrices``, of the chains' ends, middles and
    root models; module docstring); returns the largest remaining distance of the IK chains' target
    and bend from the FK ones (armature units), stopping within ``tolerance`` or the float32 floor
    (``_float32_floor``). The switches stay as they are (the IK side is evaluated whatever the switch).

    The swivel handle starts from its own pose (a pole) or from the FK pose of the bone it stands for
    (a chain root), and only the accumulated turn about the root-to-target axis is applied to it: the
    IK solution is never fed back into its start, so a chain the solver does not bring exactly onto
    the FK one (Rigify's IK stretch shortens a reachable limb by ~1.5 %) does not drift.
    """

    bones, rest = armature_object.pose.bones, armature_object.data.bones

    def rest_of(name: str) -> np.ndarray:
        return np.array(rest[name].matrix_local, dtype=float)

    wanted = {}
    for c in chains:
        wanted[c.target] = fk[c.end] @ np.linalg.inv(rest_of(c.end)) @ rest_of(c.target)
        if c.rotation:  # Blender's IK with Rotation turns the owner to the target's own orientation
            wanted[c.target][:3, :3] = fk[c.middle][:3, :3]
    bend = {c.middle: fk[c.middle][:3, 3] for c in chains}
    start = {c.swivel: (fk[c.root_model] if c.swivel == c.root and c.root_model
                        else np.array(bones[c.swivel].matrix, dtype=float)) for c in chains if c.swivel is not None}
    turn = dict.fromkeys(start, 0.0)
    tolerance = max(tolerance, _float32_floor(w[:3, 3] for w in wanted.values()))

    def offset() -> float:
        return max((max(np.linalg.norm(np.array(bones[c.target].head) - wanted[c.target][:3, 3]),
                        np.linalg.norm(np.array(bones[c.owner].head) - bend[c.middle])) for c in chains), default=0.0)

    if offset() <= tolerance:  # controls started from this pose's earlier result
        return offset()
    for _ in range(max_rounds):
        for c in chains:
            actual, current = np.array(bones[c.target].matrix, dtype=float), np.array(bones[c.control].matrix)
            new = wanted[c.target] @ np.linalg.inv(actual) @ current
            _set_matrix(armature_object, c.control, new)
            if c.swivel is not None:
                a = np.array(bones[c.root].head, dtype=float)
                axis = wanted[c.target][:3, 3] - a
                axis /= max(np.linalg.norm(axis), 1e-12)
                new = _turn_about(a, axis, turn[c.swivel]) @ start[c.swivel]
                _set_matrix(armature_object, c.swivel, new)
        view_layer.update()
        largest = 0.0
        for c in chains:
            a, b = np.array(bones[c.root].head, dtype=float), np.array(bones[c.target].head, dtype=float)
            axis = (b - a) / max(np.linalg.norm(b - a), 1e-12)
            u, v = np.array(bones[c.owner].head, dtype=float) - a, bend[c.middle] - a
            u, v = u - axis * (u @ axis), v - axis * (v @ axis)
            if c.swivel is not None and min(np.linalg.norm(u), np.linalg.norm(v)) > 1e-9:  # a straight limb: no bend
                angle = float(np.arctan2(axis @ np.cross(u, v), u @ v))
                turn[c.swivel] += angle
                largest = max(largest, abs(angle) * np.linalg.norm(v))
            largest = max(largest, np.linalg.norm(b - wanted[c.target][:3, 3]))
        if largest <= tolerance:
            break
    view_layer.update()
    return float(offset())


# --- what the rig does ---------------------------------------------------------------------------

def deforming_bone(armature_object, bone: str) -> str:
    """The bone that deforms the mesh at ``bone``'s head: itself if it deforms, else the deform bone
    whose rest head coincides with its head (Rigify: ``DEF-hand.L`` for ``ORG-hand.L``), else itself."""
    bones = armature_object.data.bones
    b = bones[bone]
    if b.use_deform:
        return bone
    head = np.array(b.head_local)
    best, dist = bone, 1e-3 * max(b.length, 1e-9)
    for other in bones:
        if other.use_deform:
            d = np.linalg.norm(np.array(other.head_local) - head)
            if d < dist:
                best, dist = other.name, d
    return best


def measured_heads(depsgraph, armature_object, bones) -> dict[str, np.ndarray]:
    """World (Blender) heads of ``bones`` as the evaluated rig has them (constraints, drivers,
    IK/FK switches applied)."""
    ev = armature_object.evaluated_get(depsgraph)
    m = ev.matrix_world
    return {b: np.array(m @ ev.pose.bones[b].head, dtype=float) for b in bones}


def measure_keyframes(scene, view_layer, armature_object, mapping: dict, keyframes, *,
                      metres_per_unit: float, above: bool = False, followers: dict | None = None,
                      moved: list | None = None, reached: list | None = None) -> list[dict[str, float]]:
    """Per keyframe, effector -> distance (mm, real unit) from the evaluated head of the bone that
    deforms the mesh there (:func:`deforming_bone` of the mapped hand/foot bone) to its target; the
    scene's current frame is restored. ``keyframes``: core keyframes (targets in the armature's core
    world, ``armature.world_to_core``); ``above``: as the targets were read (``convert.body_matrix``).
    ``followers`` (effector -> target object that follows the armature's pose, ``convert.pose_follower``):
    measured where it is at each keyframe once the pose is baked, and each one no longer where it was
    read goes into ``moved`` as ``(frame, effector, mm moved)``. (Any other target is where it was
    read: re-reading it here would miss a user's unkeyed edit the solver's frame changes put aside.)
    ``reached``: gets, per keyframe, effector -> where the bone is in the core world (as the targets)."""
    bones = {e: deforming_bone(armature_object, mapping[e]) for e in keyframes[0].targets}
    frame = core_frame(armature_object)  # the core world (the object's matrix at each frame places it)
    carrier = translation_bone(armature_object, mapping["pelvis"])  # and a bone carrying the body, if any
    current = scene.frame_current, scene.frame_subframe
    followers = followers or {}
    out = []
    with (deformation_paused(armature_object, read=followers.values()),
          enabled_while_read(disabled_objects(list(followers.values()), frames=[k.frame for k in keyframes],
                                              scene_read_only=False))):
        try:
            for key in keyframes:
                scene.frame_set(key.frame)
                heads = measured_heads(view_layer.depsgraph, armature_object, set(bones.values()))
                to_world = (np.array(armature_object.matrix_world, dtype=float)
                            @ body_matrix(armature_object, carrier, above) @ np.linalg.inv(frame))
                row = {}
                for e, t in key.targets.items():
                    target = to_world[:3, :3] @ t.position + to_world[:3, 3]
                    if e in followers:
                        now = np.array(followers[e].matrix_world.translation, dtype=float)
                        drift = float(np.linalg.norm(now - target)) * metres_per_unit * 1000.0
                        if drift > ADDON.moved_mm and moved is not None:
                            moved.append((key.frame, e, drift))
                        target = now
                    row[e] = float(np.linalg.norm(heads[bones[e]] - target)) * metres_per_unit * 1000.0
                out.append(row)
                if reached is not None:
                    back = np.linalg.inv(to_world)
                    reached.append({e: back[:3, :3] @ heads[bones[e]] + back[:3, 3] for e in key.targets})
        finally:
            scene.frame_set(current[0], subframe=current[1])
    return out


def constraint_cause(armature_object, bone: str) -> str:
    """What may move ``bone`` away from the model's pose: the constraints on it and its ancestors (with
    the bone of this armature each takes from, and then a hint to map the bones the rig is posed
    from), and the drivers of their channels."""
    adt = armature_object.animation_data
    drivers = [d for d in adt.drivers if not d.mute] if adt else []
    animated = animated_paths(armature_object)
    found, sources, b = [], [], armature_object.pose.bones[bone]
    while b is not None:
        for c in b.constraints:
            keyed = influence_path(b.name, c) in animated
            if not c.mute and (c.influence > 0 or keyed):  # an animated influence may be 0 at this frame only
                target, sub = getattr(c, "target", None), getattr(c, "subtarget", "")
                source = sub if target == armature_object else ""
                other = (f"{sub} of {target.name}" if sub else target.name) if target not in (None, armature_object) else ""
                found.append(f"{constraint_name(c)} on {b.name}" + (f" from {source or other}" if source or other else "")
                             + (" (its influence animated)" if keyed else ""))
                sources += [source] if source else []
        found += [f"a driver on {b.name} {path[1]}[{d.array_index}]" for d in drivers
                  if (path := path_bone(d.data_path)) is not None and path[0] == b.name]
        b = b.parent
    if not found:
        return "no constraints or drivers: the bone's own animation"
    hint = (f"; if the rig is posed from {', '.join(dict.fromkeys(sources))}, map those bones in the roles"
            if sources else "")
    return ", ".join(found) + hint


def rig_controls(view_layer, armature_object, model: BodyModel) -> Controls | None:
    """:func:`find_controls` on the rig as its switches and drivers have it now (the view layer
    updated first; not needed, and skipped, on a plain rig with no IK nor copied bones)."""
    if body_bones(armature_object) is None and not any(c.type in ('IK', 'COPY_TRANSFORMS', 'COPY_ROTATION', 'ARMATURE')
                                                         for pb in armature_object.pose.bones for c in pb.constraints):
        return None
    armature_object.update_tag()  # a custom property set from Python (a switch) tags nothing
    view_layer.update()
    return find_controls(armature_object, model, view_layer.depsgraph)


def _heading_turn(rotation: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) the turn about the vertical ``up`` (armature space) in ``rotation`` (3, 3): its twist
    about ``up`` (swing-twist)."""
    up = up / np.linalg.norm(up)
    angle = swing_twist(_rotation_part(rotation)[None], up)[1][0]
    return from_rotvec(up * angle)


def _set_matrix(armature_object, bone: str, matrix: np.ndarray) -> None:
    """Pose ``bone`` so it evaluates at armature-space ``matrix`` (4, 4): under the inverse of what its own
    carrying Child Of puts on it (:func:`convert.own_carrier`)."""
    from mathutils import Matrix

    armature_object.pose.bones[bone].matrix = Matrix((np.linalg.inv(own_carrier(armature_object, bone)) @ matrix).tolist())


def control_channels(view_layer, armature_object, model: BodyModel, q: np.ndarray, remembered: dict | None = None,
                     *, trusted: bool = False, frames=None, user_fcurves=()):
    """For a generated rig: ``(channels, properties)`` to key (``convert.bake_action``) so the controls
    pose the model bones as ``q`` (N, D) does, the switches on FK. For a plain rig with IK chains or
    bones that follow controls (:func:`find_controls`): its own model bones' channels
    (``convert.pose_channels``), the controls' of the others, and its IK targets' and poles' placed
    at them. None for a plain rig with neither (``convert.bake_action`` keys its bones).

    Every pose bone's basis is put back afterwards (the baked action then drives the controls).
    The armature's action stays on it while the controls are posed (a rig evaluation re-applies
    an action only at a frame change; taking it off and back costs two rebuilds of the scene's
    relations, 27 ms each on Rigify's human against 8 ms for a pose's evaluation), but for a carried
    body: its poses are posed at their frames, where the action would key the controls again. ``remembered`` (pose
    bytes -> the controls' bases found for it, filled in here): a pose met before starts from what
    was found then, and the fixpoints check it on the rig before any round (a drag re-poses only
    the keyframes it changed; a rig edited since just takes the rounds it needs); a pose not met
    before starts from what was found for the pose last baked at its row (the same keyframe before a
    drag moved it: closer than the previous row's). ``trusted``
    (a live preview's, during a drag, when the rig cannot have changed since): a remembered pose
    takes its bases as found then, unchecked, so only the poses the drag changed are posed.
    ``frames`` (N,): the frames ``q`` is baked at; when another object carries the body
    (``convert.carrying_bone``), each pose is posed with the scene at its frame, under the transform
    the carrier puts on it there. ``user_fcurves``: the user's action's, for a generated rig's root
    motion (:func:`root_motion`: those controls are not keyed, each pose is posed under their keys
    at its frame).
    """
    import bpy
    from mathutils import Matrix

    controls = rig_controls(view_layer, armature_object, model)
    if controls is None:
        return None
    bones = armature_object.pose.bones
    adt = armature_object.animation_data
    action = adt.action if adt else None
    slot = getattr(adt, "action_slot", None) if adt else None
    saved = {pb.name: pb.matrix_basis.copy() for pb in bones}
    switched = {name: bones[name][SWITCH] for name in controls.switches}
    held = {}  # (bone, property) -> its value, of the keyed properties posed under (``keyed_properties``)
    q = np.atleast_2d(q)
    model_bones = [m for m, _ in controls.pairs] + ([controls.root[0]] if controls.root else [])
    fk_bones = (set(model_bones) | set(controls.carried)
                | {b for c in controls.ik for b in (c.end, c.middle, c.root_model) if b})
    keyed = list(dict.fromkeys([*controls.bones, *controls.ik_bones, *controls.carried]))
    own = pose_channels(model, q, armature_object) if controls.own else {}  # a plain rig's model bones
    own = {name: own[name] for name in controls.own}
    basis = {c: np.empty((len(q), 4, 4)) for c in keyed}
    translation = model.skeleton.names[model.translation_joint]
    carried = frames is not None and carrying_bone(armature_object, translation) is not None
    scene, now = bpy.context.scene, (bpy.context.scene.frame_current, bpy.context.scene.frame_subframe)
    frame = core_frame(armature_object)  # the model's, read before any frame change
    with deformation_paused(armature_object):  # only this rig's bones are posed and read
        try:
            if carried and action is not None:
                adt.action = None
            for name in controls.switches:
                bones[name][SWITCH] = SWITCH_FK
            view_layer.update()
            at_rest = rest_controls(view_layer.depsgraph, armature_object, controls)
            moving = root_motion(view_layer.depsgraph, armature_object, controls, at_rest, user_fcurves) \
                if frames is not None else {}
            at_rest = [c for c in at_rest if c not in moving]
            properties = keyed_properties(armature_object, user_fcurves, controls) if frames is not None else []
            held.update(_held_properties(bones, properties))
            for c in [*keyed, *at_rest, *moving]:
                bones[c].matrix_basis.identity()
            remembered = {} if remembered is None else remembered
            order = None  # the posing order (``posing_order``), found once a pose needs posing
            for i, pose in enumerate(q):
                # a carried body's poses differ by frame: remembered by pose and frame (checked on the rig, as
                # any remembered pose is, unless ``trusted``)
                memo = pose.tobytes() + (np.float64(frames[i]).tobytes() if carried or moving or properties else b"")
                if properties:  # the user's keyed properties at this pose's frame
                    _set_properties(bones, properties, held, frames[i])
                known = remembered.get(memo)
                start = known if known is not None else remembered.get(("row", len(q), i))
                if start is not None:
                    for c in keyed:
                        bones[c].matrix_basis = Matrix(start[c].tolist())
                    if trusted and known is not None:  # the rig as that pose left it, for the next pose's fixpoint to start from
                        for c in keyed:
                            basis[c][i] = known[c]
                        continue
                for fcurves in moving.values():  # the root motion at this pose's frame
                    _pose_from(armature_object, fcurves, frames[i])
                if moving or properties:
                    armature_object.update_tag()  # a custom property set from Python tags nothing
                    view_layer.update()
                carrier = None
                if carried:  # the carrier as it is at this pose's frame (its own animation is another object's)
                    scene.frame_set(int(frames[i]))
                    carrier = body_matrix(armature_object, translation)
                fk = {b: m[0] for b, m in model_bone_matrices(armature_object, model, pose, fk_bones,
                                                               carrier=carrier, frame=frame).items()}
                for name, ch in own.items():
                    m = np.eye(4)
                    m[:3, :3] = ch["rotation"][i]
                    if ch["location"] is not None:
                        m[:3, 3] = ch["location"][i]
                    bones[name].matrix_basis = Matrix(m.tolist())
                if own:
                    view_layer.update()
                if controls.pairs:
                    order = posing_order(view_layer.depsgraph, armature_object, controls) if order is None else order
                    pose_controls(view_layer, armature_object, controls, fk, order=order,
                                  up=frame[:3, :3].T @ np.array([0.0, 1.0, 0.0]))
                place_ik(view_layer, armature_object, controls.ik, fk)
                for name in controls.carried:  # posed from its armature parent (an IK control) as placed, or none
                    bones[name].matrix_basis = Matrix((np.linalg.inv(np.array(bones[name].bone.matrix_local, dtype=float))
                                                       @ np.linalg.inv(above_matrix(armature_object, name))
                                                       @ np.linalg.inv(own_carrier(armature_object, name))
                                                       @ fk[name]).tolist())
                for c in keyed:
                    basis[c][i] = np.array(bones[c].matrix_basis, dtype=float)
                if len(remembered) > 5 * len(q):
                    remembered.clear()
                remembered[memo] = remembered["row", len(q), i] = {c: basis[c][i] for c in keyed}
        finally:
            if carried:
                scene.frame_set(now[0], subframe=now[1])
            for name, m in saved.items():
                if bones[name].matrix_basis != m:  # writes only what was posed (each write updates the rig)
                    bones[name].matrix_basis = m
            for name, value in switched.items():
                bones[name][SWITCH] = value
            for (b, k), value in held.items():
                bones[b][k] = value
            if carried and action is not None:
                adt.action = action
                if slot is not None:
                    adt.action_slot = slot
            view_layer.update()
    channels = dict(own) | {c: {"rotation": np.broadcast_to(np.eye(3), (len(q), 3, 3)),
                                "location": np.zeros((len(q), 3))} for c in at_rest}
    for c, m in basis.items():
        loc = m[:, :3, 3]
        channels[c] = {"rotation": np.stack([_rotation_part(r) for r in m[:, :3, :3]]),
                       "location": loc if np.abs(loc).max() > 1e-7 else None}
    properties = {bone_path(name, f'["{SWITCH}"]'): np.full(len(q), SWITCH_FK)
                  for name in controls.switches}
    return channels, properties
