"""Baking a core result into the scene: the ``<armature>_DataPose`` action and the result summary.

Contract: writes only actions DataPose made (marked ``convert.GENERATED_KEY``)
and the armature's DataPose result properties; the user's own action, and
the pose the armature had then, are remembered before the first bake so
``restore_action`` puts both back. The
user's animation on channels DataPose does not write (fingers, face, props,
custom properties, a driven bone's scale) is copied from that action into
the baked one, unchanged, at every bake: a regenerate takes them afresh from
the user's action (so an edit there is picked up). A baked action the
user edited since (keys added, moved or deleted: its fingerprint differs
from the bake's), or one an NLA strip plays (pushed down), is never rebuilt:
it becomes theirs, renamed aside, and a new one is baked. Keys the user added
there on the armature object's own channels (a turn and travel keyed after
Generate) are carried into that bake, and into later ones while it plays: the
targets were read where they place the body.
"""

from __future__ import annotations

import hashlib
import json
from contextlib import contextmanager

import numpy as np

from ..core.pipeline import Result
from . import controls, convert
from .problem import DataPoseError, Problem, no_report, require_armature, require_bakeable

#: an ID custom property on a baked action: the :func:`_fingerprint` of its keys as baked
FINGERPRINT_KEY = "datapose_fingerprint"
#: an ID custom property on a baked action: the object's own channels ``[data path, index]`` copied into
#: it from the user's action at that bake (so the object's keys added to it since are told from those)
FROM_USER_KEY = "datapose_from_user"


def _remember_original(obj, report=no_report) -> None:
    """Remember the user's action (and slot) and the pose as it is now (every bone's basis that is not
    at rest, every IK/FK switch), unless the armature already plays a DataPose action, or plays none
    after a bake (a Push Down of the baked action to the NLA leaves none: what was remembered stays).
    Another action of the user's made active since is remembered instead; the one it replaces, if
    nothing else uses it (its last user was this memory: the bake took it off the armature), keeps
    a fake user, so saving the file does not drop it."""
    props = obj.datapose
    adt = obj.animation_data
    act = adt.action if adt else None
    if (act is not None and act.get(convert.GENERATED_KEY)) or (act is None and props.has_original):
        return
    replaced = props.original_action
    props.original_action = act
    if replaced is not None and replaced != act and replaced.users == 0:
        replaced.use_fake_user = True
        report("WARNING", f"{obj.name}: it plays {act.name!r} now, so that is the original action Restore puts "
                          f"back; {replaced.name!r}, remembered before, is kept with a fake user")
    slot = getattr(adt, "action_slot", None) if adt else None
    props.original_slot = slot.identifier if slot is not None else ""
    props.has_original = True
    props.original_pose = json.dumps(pose_snapshot(obj))


def pose_snapshot(obj) -> dict:
    """The pose as it is now: the channels of every bone whose basis is not at rest (as set: a basis
    written back left 1e-7 in scales), and every IK/FK switch; :func:`put_pose` puts it back."""
    posed = [pb for pb in obj.pose.bones if np.abs(np.array(pb.matrix_basis) - np.eye(4)).max() > 1e-9]
    return {"channels": {pb.name: {c: list(getattr(pb, c)) for c in convert.TRANSFORMS} for pb in posed},
            "switches": {pb.name: float(pb[controls.SWITCH]) for pb in obj.pose.bones if controls.SWITCH in pb}}


def _restore_pose(obj) -> None:
    """Put back the pose :func:`_remember_original` saw (the original action then overrides what it keys)."""
    put_pose(obj, json.loads(obj.datapose.original_pose or "{}"))


@contextmanager
def users_motion(obj):
    """While DataPose's baked action plays on ``obj``, the user's own action plays in its stead, over
    the pose the rig had before the first bake (as Restore Original Action puts them back), and the
    baked action and pose again after: what reads the user's motion (Setup Targets run again) reads
    it, not the bake's. Run again after a Generate, Setup Targets had proposed keyframes from the baked
    motion and keyed the targets at the baked pose (44-70 mm from the user's clip); played over the
    baked pose, the user's action left every channel it does not key baked (Rigify's hands 235-422 mm
    off). In NLA tweak mode (the active action is the strip's, and read-only) nothing changes, nor when
    the user edited the baked action since (:func:`_edited`: it is theirs, their motion as it plays; the
    original played in its stead lost a travel keyed into it, the hands 1 m off it)."""
    props, adt = obj.datapose, obj.animation_data
    baked = adt.action if adt else None
    if (baked is None or not baked.get(convert.GENERATED_KEY) or not props.has_original or adt.use_tweak_mode
            or _edited(baked)):
        yield
        return
    slot, pose = getattr(adt, "action_slot", None), pose_snapshot(obj)
    _play_original(obj, adt)
    try:
        yield
    finally:
        adt.action = baked
        if slot is not None:
            adt.action_slot = slot
        put_pose(obj, pose)
        obj.update_tag()


def _play_original(obj, adt) -> None:
    """Make the user's original action (and slot) the active one, over the pose the rig had before the
    first bake."""
    props = obj.datapose
    adt.action = props.original_action
    slot = convert.find_slot(props.original_action, props.original_slot)
    if slot is not None:
        adt.action_slot = slot
    _restore_pose(obj)
    obj.update_tag()  # a custom property set from Python (a switch) tags nothing


def put_pose(obj, saved: dict) -> None:
    """Put back a :func:`pose_snapshot`: every bone it lacks at rest."""
    from mathutils import Matrix

    bases, channels, switches = saved.get("bases", {}), saved.get("channels", {}), saved.get("switches", {})
    for pb in obj.pose.bones:
        m, own = bases.get(pb.name), channels.get(pb.name)  # ``bases``: remembered by an earlier version
        if own is not None:
            for c in convert.TRANSFORMS:
                setattr(pb, c, own[c])
        else:
            pb.matrix_basis = Matrix(np.reshape(m, (4, 4)).tolist()) if m is not None else Matrix.Identity(4)
        if pb.name in switches and controls.SWITCH in pb:
            pb[controls.SWITCH] = switches[pb.name]


def _original_fcurves(props) -> list:
    """The F-curves of the remembered user action that animated the armature (its slot's on 4.4+)."""
    action = props.original_action
    slot = convert.find_slot(action, props.original_slot)
    if action is None or (slot is None and convert.is_slotted(action)):
        return []  # no action, or a slotted one whose slot is gone (it animated nothing)
    return convert.action_fcurves(action, slot)


def _added_object_fcurves(action, slot_id: str, kept: list) -> list:
    """The F-curves of the armature object's own channels (its transform, its custom properties: no
    bone's; its slot's, ``slot_id``) in the baked ``action`` that the user's action gives neither now
    (``kept``) nor gave when it was baked (``FROM_USER_KEY``): keys the user added to the baked action,
    or carried from it before (a turn and travel keyed after Generate: the next bake lacked them and the
    hands ended 638 mm off where the targets had been read). A channel the user's own action gave and
    lost since (deleted there) is not: their edit is picked up."""
    given = {(fc.data_path, fc.array_index) for fc in kept}
    given |= {(path, index) for path, index in json.loads(action.get(FROM_USER_KEY, "[]"))}
    slot = convert.find_slot(action, slot_id)
    if slot is None and convert.is_slotted(action) and len(action.slots):
        return []  # the object's slot is gone: nothing of it to carry
    return [fc for fc in convert.action_fcurves(action, slot)
            if convert.path_bone(fc.data_path) is None and (fc.data_path, fc.array_index) not in given]


def _fingerprint(action, legacy: bool = False) -> str:
    """A digest of every F-curve of ``action``: its channel (a bone's without the bone's name: renaming
    a bone rewrites the paths, and was taken for an edit), keys (frames, values, handles, interpolation),
    modifiers and mute flag. ``legacy``: the digest of earlier versions (the names kept, no prefix)."""
    digest = hashlib.blake2b(digest_size=16)
    for fc in convert.action_fcurves(action):
        n = len(fc.keyframe_points)
        bone = None if legacy else convert.path_bone(fc.data_path)
        path = fc.data_path if bone is None else convert.bone_path("", bone[1])
        digest.update(f"{path}[{fc.array_index}] {n} {len(fc.modifiers)} {fc.mute};".encode())
        for attr, size, dtype in (("co", 2, np.float32), ("handle_left", 2, np.float32),
                                  ("handle_right", 2, np.float32), ("interpolation", 1, np.int32)):
            values = np.empty(size * n, dtype)
            fc.keyframe_points.foreach_get(attr, values)
            digest.update(values.tobytes())
    return digest.hexdigest() if legacy else "2:" + digest.hexdigest()


def _edited(action) -> bool:
    """Whether ``action``, baked by DataPose, was edited since (its fingerprint changed)."""
    stored = action.get(FINGERPRINT_KEY)
    return stored is not None and stored != _fingerprint(action, legacy=not stored.startswith("2:"))


def _in_nla(action) -> bool:
    """Whether an NLA strip of any object plays ``action`` (a Push Down keeps a take there)."""
    import bpy

    return any(strip.action == action for ob in bpy.data.objects if ob.animation_data
               for track in ob.animation_data.nla_tracks for strip in track.strips)


def _keep(obj, action, report, suffix: str, why: str) -> None:
    """The baked ``action`` becomes the user's: unmarked (never rebuilt), a fake user (kept unassigned),
    renamed ``<name><suffix>`` so the new bake takes its name; ``why``, in the warning, says what the
    user did with it."""
    name = action.name
    for key in (convert.GENERATED_KEY, FINGERPRINT_KEY, convert.OWNER_KEY):
        if key in action:
            del action[key]
    action.use_fake_user = True
    action.name = convert.id_name(name, suffix)
    report("WARNING", f"{obj.name}: {name} {why}; it is kept as action {action.name!r} (yours now, never "
                      f"rebuilt) and {name} is baked anew")


def bake(context, obj, problem: Problem, result: Result, remembered: dict | None = None, *,
         summarise: bool = True, during_drag: bool = False, keys_only: bool = False, report=no_report) -> object:
    """Bake a result into ``<armature>_DataPose`` (rebuilt in place when it exists) and store the summary
    (``summarise``; a live preview leaves the last measured one). ``remembered``: a generated rig's
    control poses found by earlier bakes of this solver (``controls.control_channels``);
    ``during_drag`` (a live preview's): they are taken unchecked, so only the poses the drag
    changed pose the controls (the frames between the moved keyframe's neighbours; the regenerate
    when the drag pauses checks them all again); ``keys_only``: the keyframes only whatever the panel
    says (``solver._follow_the_rig``'s rounds, which measure the keyframes).

    A target the whole body cannot reach is baked at the closest reach: its
    keyframe's ``out_of_reach`` names it with the miss (the panel shows it in
    red) and the result's warnings say so. The user's other animation is
    kept, and so is an edit of the baked action (see the module docstring).
    """
    import bpy

    props = obj.datapose
    require_bakeable(obj)
    _remember_original(obj, report)
    frames = [k.frame for k in problem.keyframes]
    if props.bake_every_frame and not keys_only:
        bake_frames, q, ipo = list(range(frames[0], frames[-1] + 1)), result.frames_q, "LINEAR"
    else:
        bake_frames, q, ipo = frames, result.keyframe_q, "BEZIER"
    name = convert.id_name(obj.name, "_DataPose")
    action = (props.result_action  # else the one made for it (a name may be cut short), else by name
              or next((a for a in bpy.data.actions if convert.marked_for(a, obj)), None)
              or bpy.data.actions.get(name))
    keep = _original_fcurves(props)
    from_user = [[fc.data_path, fc.array_index] for fc in keep if convert.path_bone(fc.data_path) is None]
    adt = obj.animation_data
    read_with = adt.action if adt else None  # the targets were read with it playing
    slot_id = getattr(getattr(adt, "action_slot", None), "identifier", "")
    carried, rebuilt = [], None  # the object's keys added to the baked action, read with it
    if action is not None and (not action.get(convert.GENERATED_KEY) or action == props.original_action
                               or not convert.made_for(action, obj)):
        action = None  # never rebuild an action DataPose did not make, or made for another armature
    elif action is not None and _edited(action):
        if action == read_with:
            carried = _added_object_fcurves(action, slot_id, keep)
        _keep(obj, action, report, "_edited", "was edited after DataPose baked it")
        action = None
    elif action is not None and _in_nla(action):
        _keep(obj, action, report, "_NLA", "is in an NLA strip (pushed down, a take kept)")
        action = None
    elif action is not None and action == read_with:
        rebuilt = action  # rebuilt in place: the keys carried into it before are taken from a copy
    playing = obj.animation_data.action if obj.animation_data else None
    if (playing is not None and playing != action and playing.get(convert.GENERATED_KEY)
            and playing != props.original_action and not playing.use_fake_user):
        # a DataPose action the user made active (a copy of the baked one, perhaps edited): kept
        playing.use_fake_user = True
        report("WARNING", f"{obj.name}: the action it played, {playing.name!r}, is not the one DataPose rebuilds; "
                          f"it is kept (with a fake user) and the result is baked into {(action.name if action else name)!r}")
    channels, properties = (controls.control_channels(context.view_layer, obj, problem.model, q, remembered,
                                                      trusted=during_drag, frames=bake_frames, user_fcurves=keep)
                            or (None, None))
    copy = rebuilt.copy() if rebuilt is not None and _added_object_fcurves(rebuilt, slot_id, keep) else None
    try:
        if copy is not None:
            carried = _added_object_fcurves(copy, slot_id, keep)
        action = convert.bake_action(obj, problem.model, q, bake_frames, name=name, interpolation=ipo,
                                     action=action, keep=keep + carried, channels=channels,
                                     properties=properties, carried_above=problem.above)
    finally:
        if copy is not None:
            bpy.data.actions.remove(copy)
    action[FINGERPRINT_KEY] = _fingerprint(action)
    action[FROM_USER_KEY] = json.dumps(from_user)
    convert.mark_made_for(action, obj)
    for empty in props.empties().values():  # a mark from before ids (the armature's name) becomes its id
        if convert.marked_for(empty, obj) and empty[convert.OWNER_KEY] != obj[convert.ID_KEY]:
            convert.mark_made_for(empty, obj)
    props.result_action = action
    if not summarise:
        return action
    entries = result.report["keyframes"]
    for k, entry in zip(props.keyframes, entries, strict=True):
        k.error_mm = max(entry["effector_error_mm"].values(), default=0.0)
        k.balance_inside = bool(entry["com_inside_support"])
        k.out_of_reach = ", ".join(f"{e} {mm:.1f} mm" for e, mm in entry["out_of_reach_mm"].items())
        if entry.get("reference_frame") is not None and problem.reference_q is not None:
            k.reference_frame = int(entry["reference_frame"]) + problem.options.reference_start
    props.max_error_mm = max((k.error_mm for k in props.keyframes), default=0.0)
    return action


def restore_action(obj, *, report=no_report) -> None:
    """Put the user's original action (and slot) back on the armature, and the pose it had before the
    first bake on the channels that action does not key (else they would keep the baked pose)."""
    require_bakeable(require_armature(obj), restoring=True)
    props = obj.datapose
    if not props.has_original:
        raise DataPoseError(f"{obj.name}: nothing to restore (DataPose has not baked an action yet)")
    _play_original(obj, obj.animation_data or obj.animation_data_create())
    report("INFO", f"{obj.name}: restored action "
                   + (props.original_action.name if props.original_action else "(none)"))
