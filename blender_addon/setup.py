"""Setup: the role mapping (Auto Map), the reference import and the target empties.

Contract: these functions create or change only the armature's DataPose
properties, the target empties (new ones, or keys at keyframes an empty
lacks) and the imported reference armature; they never touch the
armature's own action (while DataPose's baked action plays, Setup Targets
reads the user's in its stead and puts the baked one back: ``bake.users_motion``).
Bad input raises ``DataPoseError`` before anything
changes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.config import ADDON
from ..core.mapping import OPTIONAL_ROLES, ROLES, MappingError, resolve_mapping
from ..core.model import BodyModel
from ..core.retarget import source_up, swapped_message, swapped_sides
from ..core.targets import EFFECTORS
from . import bake, convert
from .armature import skeleton_from_armature
from .problem import DataPoseError, body_model, no_report, require_armature, require_posed, resolve


def _partial_mapping(skeleton, error: MappingError) -> dict:
    """The detected roles when some are missing (``error``): detection anchored on each missing role's
    first candidate (then blanked), so the panel shows what was found; where that fails too, or a
    missing role has no candidate, what the detection itself found (a one-armed rig's panel was
    left empty)."""
    missing = error.missing
    anchors = {role: cands[0] for role, cands in missing.items() if cands}
    try:
        found = resolve_mapping(skeleton, anchors) if len(anchors) == len(missing) else error.found
    except MappingError:
        found = error.found
    return {r: None if r in missing else found.get(r) for r in ROLES}


def auto_map(obj, *, report=no_report) -> list[str]:
    """Detect the role -> bone mapping of ``obj`` into ``obj.datapose.mapping``.

    Returns the required roles left unmapped (reported as an error, each with
    candidate bones); optional roles the rig lacks are reported as info.
    """
    require_armature(obj)
    skeleton = skeleton_from_armature(obj)
    missing: dict[str, list[str]] = {}
    try:
        mapping = resolve_mapping(skeleton)
    except MappingError as e:
        missing = e.missing
        message = str(e)
        mapping = _partial_mapping(skeleton, e)
    items = obj.datapose.mapping
    old = {it.role: it.bone for it in items}
    items.clear()
    for role in ROLES:
        it = items.add()
        it.role, it.optional = role, role in OPTIONAL_ROLES
        bone = mapping.get(role)
        if bone is None and missing:
            bone = old.get(role) or ""
            bone = bone if bone in obj.data.bones else ""  # keep the user's choice if it still exists
        it.bone = bone or ""
        it.candidates = ", ".join(missing.get(role, []))
    if missing:
        report("ERROR", f"{obj.name}: {message}")
        return list(missing)
    absent = [r for r in ROLES if mapping[r] is None]
    mapped = sum(1 for r in ROLES if mapping[r])
    report("INFO", f"{obj.name}: mapped {mapped} roles" + (f" (not on this rig: {', '.join(absent)})"
                                                           if absent else ""))
    return []


def import_reference(context, obj, filepath: str, *, report=no_report):
    """Import a BVH with Blender's importer, scaled to ``obj``'s leg length, and make it the reference."""
    import bpy

    from ..core.bvh import BvhError, read_bvh, require_frames

    require_armature(obj)
    model = body_model(obj)
    unmapped, up = None, "+y"
    try:
        clip = read_bvh(filepath)
        require_frames(clip, "reference")  # before Blender's importer, which raised IndexError
        try:
            source = BodyModel(clip.skeleton, resolve_mapping(clip.skeleton))
            scale = model.leg_length / source.leg_length
            pos = clip.to_motion().world()[1]
            up = source_up(source, pos)
            if swapped_sides(source, pos):  # measured in the body's own frame: any up axis reads alike
                report("WARNING", f"reference {filepath}: {swapped_message(source)} (its DataPose Mapping)")
        except MappingError as e:  # usable once its roles are mapped by hand: scale by height instead
            unmapped = e
            scale = _height(model.rest_world_pos) / max(_height(clip.skeleton.rest_pose()[1]), 1e-9)
    except (OSError, BvhError, ValueError) as e:
        raise DataPoseError(f"cannot use {filepath} as a reference: {e}") from None
    view_layer = context.view_layer
    source = f"{Path(filepath).resolve()}|{scale:.6g}"  # the file, at this scale
    again = next((o for o in context.scene.objects if o.type == 'ARMATURE' and o.get(REFERENCE_KEY) == source
                  and convert.marked_for(o, obj)), None)
    if again is not None:  # imported for this armature before: used again, not imported once more
        obj.datapose.reference = again
        report("INFO", f"reference {again.name}: imported from {filepath} before, used again")
        return again
    before, now = set(bpy.data.objects), (context.scene.frame_current, context.scene.frame_subframe)
    try:
        result = bpy.ops.import_anim.bvh(filepath=str(filepath), global_scale=scale, rotate_mode='NATIVE',
                                         axis_forward=_IMPORT_AXES[up][0], axis_up=_IMPORT_AXES[up][1])
    except RuntimeError as e:  # the importer's own error (a traceback): keep its last line
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip() and not ln.startswith("Location:")]
        result, failure = set(), lines[-1] if lines else "failed"
    else:
        failure = ""
    finally:  # the importer sets the frame back without its subframe
        context.scene.frame_set(now[0], subframe=now[1])
    new = [o for o in bpy.data.objects if o not in before]
    armatures = [o for o in new if o.type == 'ARMATURE']
    if 'FINISHED' not in result or not armatures:
        for o in new:  # nothing half-imported stays behind
            bpy.data.objects.remove(o)
        raise DataPoseError(f"Blender's BVH importer could not read {filepath}" + (f": {failure}" if failure else ""))
    ref = armatures[0]
    ref[REFERENCE_KEY] = source
    convert.mark_made_for(ref, obj)
    for o in view_layer.objects:
        o.select_set(False)
    view_layer.objects.active = obj
    obj.select_set(True)
    obj.datapose.reference = ref
    report("INFO", f"reference {ref.name} imported at scale {scale:.4g} (leg length {model.leg_length:.3f})"
                   + (f", standing: its file has {up} up (the performer stands along it)" if up != "+y" else ""))
    if unmapped is not None:
        report("WARNING", f"reference {ref.name}: {unmapped}: select it and map these roles in its DataPose "
                          "Mapping before generating")
    return ref


#: a BVH world's up axis (``retarget.source_up``) -> Blender's importer's (axis_forward, axis_up) standing it
#: upright: BVH's own convention for +y; a Z-up file (3ds Max, Biped) imported as Y up lay on its back, and the
#: reference with it (a grader's finding: trunk 55-109 deg from the vertical, suggested frames bunched)
_IMPORT_AXES = {"+y": ('-Z', 'Y'), "-y": ('Z', '-Y'), "+z": ('Y', 'Z'), "-z": ('-Y', '-Z'),
                "+x": ('-Z', 'X'), "-x": ('-Z', '-X')}


#: on a reference armature Import Reference made: the file it came from and its scale (``convert.OWNER_KEY``:
#: the armature it was made for)
REFERENCE_KEY = "datapose_reference_file"


def _height(positions) -> float:
    """Vertical (core Y) extent of rest joint positions (J, 3)."""
    y = np.asarray(positions, float)[:, 1]
    return float(y.max() - y.min())


def keyframe_frames(context, obj, mapping: dict, *, source: str = "AUTO", report=no_report) -> list[int]:
    """Frames where the armature's own action keys the body ("KEYS", :func:`_keyed_frames`), the
    scene markers ("MARKERS"), or keys else markers ("AUTO"). Keys at subframes are taken at the
    nearest whole frame, said in a WARNING."""
    frames, subframes = _keyed_frames(context, obj, mapping) if source in ("AUTO", "KEYS") else ([], [])
    if frames and subframes:
        report("WARNING", f"{obj.name}: keys at subframes " + ", ".join(f"{f:g}" for f in subframes[:6])
               + (" ..." if len(subframes) > 6 else "") + " are taken at the nearest whole frames "
               + ", ".join(str(int(np.rint(f))) for f in subframes[:6]) + " (keyframes are whole frames)")
    if source == "MARKERS" or (source == "AUTO" and not frames):
        frames = _marker_frames(context.scene)
    return frames


def _keyed_frames(context, obj, mapping: dict) -> tuple[list[int], list[float]]:
    """Frames where the armature's own action (the user's when DataPose's is showing) keys a channel
    that moves a hand or foot: the object's transform, or a bone that moves a mapped hand/foot bone
    (``convert.moving_bones``: its ancestors and constraint targets). Keys on fingers, face, props or
    custom properties alone make no keyframe. Returns the frames (whole, rounded) and the keys'
    subframes, if any."""
    props = obj.datapose
    adt = obj.animation_data
    act = adt.action if adt else None
    if act is not None and act.get(convert.GENERATED_KEY) and props.has_original:
        act, slot = props.original_action, convert.find_slot(props.original_action, props.original_slot)
        if act is None:
            return [], []
        fcurves = convert.action_fcurves(act, slot)
    else:
        fcurves = convert.object_fcurves(obj)
    movers = convert.moving_bones(obj, [mapping[e] for e in EFFECTORS], context.view_layer.depsgraph)
    frames, subframes = set(), set()
    for fc in fcurves:
        bone = convert.path_bone(fc.data_path)
        if bone is None:
            moves = fc.data_path in convert.OBJECT_TRANSFORMS
        else:
            moves = bone[0] in movers and bone[1] in convert.TRANSFORMS
        if moves:
            frames.update(int(np.rint(k.co[0])) for k in fc.keyframe_points)
            subframes.update(k.co[0] for k in fc.keyframe_points if abs(k.co[0] - np.rint(k.co[0])) > 1e-4)
    return sorted(frames), sorted(subframes)


def _marker_frames(scene) -> list[int]:
    return sorted({m.frame for m in scene.timeline_markers})


def motion_extremes(frames, positions, *, count: int = ADDON.proposed_keyframes) -> list[int]:
    """Up to ``count`` of ``frames`` at a motion's extremes, the first and last included.

    ``positions`` (N, E, 3) are E effector positions at the N increasing
    ``frames``. The candidates are the frames where the effectors' summed
    speed has a local minimum (a hand or foot stops, reverses or turns).
    From the first and last frame on, the candidate farthest (over the
    effectors) from the piecewise-linear interpolation of the frames chosen
    so far is added, until ``count`` are chosen or every candidate lies on it
    (within 1e-6 of the motion's extent). Returns the chosen frames, sorted.
    """
    t = np.asarray(frames, dtype=float)
    p = np.asarray(positions, dtype=float).reshape(len(t), -1, 3)
    speed = np.linalg.norm(np.gradient(p, t, axis=0), axis=2).sum(axis=1)
    inner = np.arange(1, len(t) - 1)
    candidates = inner[(speed[inner] < speed[inner - 1]) & (speed[inner] <= speed[inner + 1])]
    flat = p.reshape(len(t), -1)
    tolerance = 1e-6 * float(np.ptp(flat, axis=0).max())
    chosen = [0, len(t) - 1]
    while len(chosen) < count:
        idx = sorted(chosen)
        line = np.column_stack([np.interp(t, t[idx], flat[idx, c]) for c in range(flat.shape[1])])
        off = np.linalg.norm((flat - line).reshape(p.shape), axis=2).max(axis=1)
        pool = np.setdiff1d(candidates, chosen)
        if not len(pool) or off[pool].max() <= tolerance:
            break
        chosen.append(int(pool[np.argmax(off[pool])]))
    return [int(frames[i]) for i in sorted(chosen)]


def _effector_samples(obj, scene, mapping, frames) -> dict[int, dict]:
    """frame -> effector -> world position (Blender) at ``frames`` (at most ``AddonConfig.max_samples`` of them, evenly,
    the last included), with one ``scene.frame_set`` each; the current frame is restored."""
    step = -(-len(frames) // ADDON.max_samples)
    frames = sorted(set(frames[::step]) | {frames[-1]})
    current = scene.frame_current, scene.frame_subframe
    out = {}
    try:
        for f in frames:
            scene.frame_set(f)
            out[f] = convert.effector_world_positions(obj, mapping)
    finally:
        scene.frame_set(current[0], subframe=current[1])
    return out


def setup_targets(context, obj, *, source: str = "AUTO", max_keyframes: int = ADDON.dense_keys,
                  proposed_keyframes: int = ADDON.proposed_keyframes, report=no_report) -> dict:
    """Keyframes from the armature's keys (or markers) and four target empties keyed there.

    Empties ``<armature>_left_hand`` etc. are created at the wrists/ankles of
    each keyframe, or reused (the props' or same-named ones): a reused empty
    keeps its existing keys and only gets keys at keyframes it lacks.

    A dense action (keys at more than ``max_keyframes`` frames, e.g. mocap)
    gets sparse keyframes instead, said in a WARNING: with ``source`` "AUTO"
    the scene's markers when there are at least 2, else (and with "KEYS") up
    to ``proposed_keyframes`` of its keyed frames at the motion's extremes
    (:func:`motion_extremes` of the wrists and ankles sampled over the action).
    Other objects' unkeyed edits are kept through its frame changes (``convert.unkeyed_edits_kept``).
    Returns effector -> empty.
    """
    require_posed(require_armature(obj))
    convert.claim_id(obj, shared=True)  # a copy takes its own id here; of copies none told apart, this one keeps it
    ours = (obj, *(ob for e in EFFECTORS if (ob := _target_empty(obj, e)) is not None))  # keyed here
    with convert.unkeyed_edits_kept(context.scene, skip=ours), bake.users_motion(obj):
        return _setup_targets(context, obj, source=source, max_keyframes=max_keyframes,
                              proposed_keyframes=proposed_keyframes, report=report)


def _setup_targets(context, obj, *, source: str, max_keyframes: int, proposed_keyframes: int, report) -> dict:
    import bpy

    if proposed_keyframes < 2:
        raise DataPoseError(f"proposed keyframes must be at least 2, got {proposed_keyframes}")
    scene = context.scene
    mapping = resolve(obj)
    frames = keyframe_frames(context, obj, mapping, source=source, report=report)
    if len(frames) < 2:
        where = {"KEYS": "the armature's action", "MARKERS": "the scene's markers"}.get(
            source, "the armature's action or the scene's markers")
        adt = obj.animation_data
        nla = ("; its animation is in NLA strips, and only the active action is read: make a strip's "
               "action the active one") if source != "MARKERS" and adt and adt.action is None and adt.nla_tracks else ""
        raise DataPoseError(f"at least 2 keyframes are needed, found {len(frames)} in {where}: "
                            f"key the armature at two or more frames or add timeline markers{nla}")
    props = obj.datapose
    model = body_model(obj, mapping)
    key_frames = _keyed_frames(context, obj, mapping)[0] if source in ("AUTO", "KEYS") else []
    if len(key_frames) > max_keyframes:
        markers = _marker_frames(scene)
        if source == "AUTO" and len(markers) >= 2:  # the frames the user marked: said, not warned
            frames, how, level = markers, f"the scene's {len(markers)} markers", "INFO"
        else:
            samples = _effector_samples(obj, scene, mapping, key_frames)
            positions = [[heads[e] for e in EFFECTORS] for heads in samples.values()]
            frames = motion_extremes(list(samples), positions, count=proposed_keyframes)
            how, level = f"{len(frames)} keyframes at the motion's extremes", "WARNING"
        report(level, f"{obj.name}: the action has {len(key_frames)} keyed frames; using {how}: "
                      + ", ".join(map(str, frames)))
    size = ADDON.target_size * model.leg_length
    empties = {}
    for e in EFFECTORS:
        ob = _target_empty(obj, e)
        if ob is None:
            name = convert.id_name(obj.name, f"_{e}")
            ob = bpy.data.objects.new(name, None)
            if ob.name != name:
                owner = convert.owner_of(bpy.data.objects.get(name) or ob)
                whose = (f"is a DataPose target of {owner.name}" if owner not in (None, convert.SHARED)
                         else "is not one of this armature's DataPose targets")
                report("WARNING", f"{name} {whose}: left as it is; the {e} target is {ob.name}")
            ob.empty_display_type = 'SPHERE' if e.endswith("hand") else 'CUBE'
            ob.empty_display_size = size
            ob[EFFECTOR_KEY] = e
            convert.mark_made_for(ob, obj)
        elif convert.OWNER_KEY in ob:  # re-marked: its mark becomes this armature's id (an armature's name, or
            convert.mark_made_for(ob, obj)  # the id of one gone, before)
        if ob.name not in scene.objects:
            scene.collection.objects.link(ob)
        empties[e] = ob
    keyed = {e: set(convert.action_key_frames(ob)) for e, ob in empties.items()}
    added = {e: [] for e in empties}  # frames keyed into each empty
    current = scene.frame_current, scene.frame_subframe
    try:
        for f in frames:
            scene.frame_set(f)
            heads = convert.effector_world_positions(obj, mapping)
            for e, ob in empties.items():
                if f in keyed[e]:
                    continue
                ob.matrix_world.translation = heads[e]
                ob.keyframe_insert("location", frame=f)
                added[e].append(f)
    finally:
        scene.frame_set(current[0], subframe=current[1])  # the user's subframe too
    for e, ob in empties.items():
        if added[e] and EFFECTOR_KEY not in ob:  # the user's own empty, picked as a target
            where = e.replace("_", " ").replace("hand", "wrist").replace("foot", "ankle")
            report("WARNING", f"{ob.name}, your own empty picked as the {e.replace('_', ' ')} target: keyed at the "
                              f"{where} at frames {', '.join(map(str, added[e]))}, "
                              + ("where its action had no key" if keyed[e] else "moved from where it was")
                              + " (undo to take them back)")
    for e, ob in empties.items():
        setattr(props, e, ob)
    old = {k.frame: (k.use_reference_frame, k.reference_frame) for k in props.keyframes}
    props.keyframes.clear()
    for f in frames:
        k = props.keyframes.add()
        k.frame = f
        if f in old:
            k.use_reference_frame, k.reference_frame = old[f]
    report("INFO", f"{len(frames)} keyframes ({', '.join(map(str, frames))}); targets "
                   + ", ".join(ob.name for ob in empties.values()))
    return empties


#: on a target empty Setup Targets made: its effector (beside ``convert.OWNER_KEY``, its armature)
EFFECTOR_KEY = "datapose_effector"


def _target_empty(obj, effector: str):
    """The empty to reuse as ``obj``'s ``effector`` target: the one picked in its settings, else the one
    Setup Targets made for it, else a target empty Setup Targets made named ``<armature>_<effector>``;
    never one made for another armature (a copy of the armature copies its settings, which point at
    the original's), nor the user's own object of that name (it was keyed into, its animation changed),
    nor an object that is not an empty. None: make one."""
    import bpy

    def usable(ob):
        return ob is not None and ob.type == 'EMPTY' and convert.made_for(ob, obj)

    picked = getattr(obj.datapose, effector)
    if usable(picked):
        return picked
    made = next((o for o in bpy.data.objects if o.get(EFFECTOR_KEY) == effector and convert.marked_for(o, obj)), None)
    if made is not None and made.type == 'EMPTY':
        return made
    named = bpy.data.objects.get(convert.id_name(obj.name, f"_{effector}"))
    return named if usable(named) and named.get(EFFECTOR_KEY) == effector else None
