"""What the DataPose operators do, as plain functions (the operators are a thin UI over these).

Every function takes the armature object (and the scene) explicitly, keyword
options, and an injectable ``report(level, message)`` (``level`` one of
"INFO", "WARNING", "ERROR"); bad input raises :class:`DataPoseError` (its
message is meant for the user) *before* anything is changed. A target the
whole body cannot reach is no error: the closest reach is baked, the keyframe
is marked (``out_of_reach``) and each such target is reported as a WARNING.

The solver state lives in a module-level cache keyed by the armature
object's name: ``regenerate`` re-uses the cached ``Generator`` (its
``move_targets`` re-learns, once, only the keyframes the moved targets touch)
as long as the problem's fingerprint (mapping, reference and its action's
keys, settings, keyframe frames, armature transform) is unchanged, and falls
back to a full ``generate`` otherwise. bpy is imported inside the functions only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..core.mapping import OPTIONAL_ROLES, ROLES, MappingError, resolve_mapping
from ..core.model import BodyModel
from ..core.pipeline import Generator, Options, Result
from ..core.reference import suggest_reference_frames as core_suggest
from ..core.retarget import retarget
from ..core.search import Settings
from ..core.targets import EFFECTORS
from . import convert
from .armature import skeleton_from_armature


class DataPoseError(ValueError):
    """Bad input; the message says what is wrong and what to do."""


def _no_report(level: str, message: str) -> None:
    pass


@dataclass
class Problem:
    """Everything a generate needs, read from the armature's DataPose properties."""

    model: BodyModel
    keyframes: list
    reference_q: np.ndarray | None
    reference_start: int
    options: Options
    fingerprint: tuple


@dataclass
class CacheEntry:
    fingerprint: tuple
    generator: Generator
    problem: Problem


#: armature object name -> CacheEntry (the live solver state)
CACHE: dict[str, CacheEntry] = {}
#: (reference key (object, action, frame range, keys, mapping), character fingerprint) -> retargeted reference q
_REFERENCE_CACHE: dict[tuple, np.ndarray] = {}
#: (character fingerprint, stored mapping) -> (resolved mapping, body model)
_MODEL_CACHE: dict[tuple, tuple[dict, BodyModel]] = {}


# --- checks --------------------------------------------------------------------------------------

def require_armature(obj):
    if obj is None or getattr(obj, "type", None) != 'ARMATURE':
        raise DataPoseError("no active armature: select the character's armature first")
    return obj


def _scene_objects(scene) -> set:
    return {o.name for o in scene.objects}


def resolve(obj) -> dict:
    """The armature's role -> bone mapping (stored entries as given, the rest detected).

    Raises DataPoseError naming the unmapped roles and their candidate bones.
    """
    try:
        return resolve_mapping(skeleton_from_armature(obj), _stored_mapping(obj))
    except MappingError as e:
        raise DataPoseError(f"{obj.name}: {e}") from None


def _stored_mapping(obj) -> dict | None:
    """The armature's DataPose mapping entries naming existing bones (None: none, detect everything)."""
    return {k: v for k, v in obj.datapose.mapping_dict().items() if v in obj.data.bones} or None


def _partial_mapping(skeleton, missing: dict) -> dict:
    """The detected roles when some are missing: detection anchored on each missing role's first
    candidate (then blanked), so the panel shows what was found; all None if that fails too."""
    anchors = {role: cands[0] for role, cands in missing.items() if cands}
    try:
        found = resolve_mapping(skeleton, anchors) if len(anchors) == len(missing) else {}
    except MappingError:
        found = {}
    return {r: None if r in missing else found.get(r) for r in ROLES}


# --- auto map ------------------------------------------------------------------------------------

def auto_map(obj, *, report=_no_report) -> list[str]:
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
        mapping = _partial_mapping(skeleton, missing)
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


# --- reference -----------------------------------------------------------------------------------

def _model(obj, mapping=None) -> BodyModel:
    mapping = mapping or resolve(obj)
    try:
        return convert.character_model(obj, mapping)
    except ValueError as e:
        raise DataPoseError(f"{obj.name}: {e}") from None


def import_reference(context, obj, filepath: str, *, report=_no_report):
    """Import a BVH with Blender's importer, scaled to ``obj``'s leg length, and make it the reference."""
    import bpy

    from ..core.bvh import BvhError, read_bvh

    require_armature(obj)
    model = _model(obj)
    unmapped = None
    try:
        clip = read_bvh(filepath)
        try:
            scale = model.leg_length / BodyModel(clip.skeleton, resolve_mapping(clip.skeleton)).leg_length
        except MappingError as e:  # usable once its roles are mapped by hand: scale by height instead
            unmapped = e
            scale = _height(model.rest_world_pos) / max(_height(clip.skeleton.rest_pose()[1]), 1e-9)
    except (OSError, BvhError, ValueError) as e:
        raise DataPoseError(f"cannot use {filepath} as a reference: {e}") from None
    view_layer = context.view_layer
    before = set(bpy.data.objects)
    try:
        result = bpy.ops.import_anim.bvh(filepath=str(filepath), global_scale=scale, rotate_mode='NATIVE',
                                         axis_forward='-Z', axis_up='Y')
    except RuntimeError as e:  # the importer's own error (a traceback): keep its last line
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip() and not ln.startswith("Location:")]
        result, failure = set(), lines[-1] if lines else "failed"
    else:
        failure = ""
    new = [o for o in bpy.data.objects if o not in before]
    armatures = [o for o in new if o.type == 'ARMATURE']
    if 'FINISHED' not in result or not armatures:
        for o in new:  # nothing half-imported stays behind
            bpy.data.objects.remove(o)
        raise DataPoseError(f"Blender's BVH importer could not read {filepath}" + (f": {failure}" if failure else ""))
    ref = armatures[0]
    for o in view_layer.objects:
        o.select_set(False)
    view_layer.objects.active = obj
    obj.select_set(True)
    obj.datapose.reference = ref
    report("INFO", f"reference {ref.name} imported at scale {scale:.4g} (leg length {model.leg_length:.3f})")
    if unmapped is not None:
        report("WARNING", f"reference {ref.name}: {unmapped}: select it and map these roles in its DataPose "
                          "Mapping before generating")
    return ref


def _height(positions) -> float:
    """Vertical (core Y) extent of rest joint positions (J, 3)."""
    y = np.asarray(positions, float)[:, 1]
    return float(y.max() - y.min())


def _cached_model(obj) -> tuple[dict, BodyModel]:
    """The resolved mapping and body model of ``obj`` (cached on its rest pose and stored mapping)."""
    key = (_character_key(obj), tuple(sorted(obj.datapose.mapping_dict().items())),
           tuple(b.name for b in obj.data.bones))
    if key not in _MODEL_CACHE:
        mapping = resolve(obj)
        if len(_MODEL_CACHE) > 8:
            _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = (mapping, _model(obj, mapping))
    return _MODEL_CACHE[key]


def _reference_key(ref) -> tuple:
    """Changes when the reference's action, its frame range, its keys, its transform or its stored mapping
    change (the keys by a cheap digest: F-curve count, key count and the sum of the key coordinates)."""
    adt = ref.animation_data
    if adt is None or adt.action is None:
        raise DataPoseError(f"reference {ref.name} has no action: pick an armature with a motion")
    start, end = (int(np.rint(v)) for v in adt.action.frame_range)
    fcurves = convert.object_fcurves(ref)
    keys, total = 0, 0.0
    for fc in fcurves:
        n = len(fc.keyframe_points)
        if n:
            co = np.empty(2 * n)
            fc.keyframe_points.foreach_get("co", co)
            keys, total = keys + n, total + float(co.sum())
    return (ref.name, adt.action.name, start, end, len(fcurves), keys, round(total, 6),
            tuple(np.round(np.array(ref.matrix_world), 6).ravel()),
            tuple(sorted(ref.datapose.mapping_dict().items())))


def _reference_motion(obj, ref, model, scene):
    ref_key = _reference_key(ref)
    start, end = ref_key[2], ref_key[3]
    key = (ref_key, _character_key(obj))
    if key not in _REFERENCE_CACHE:
        try:
            ref_skeleton = skeleton_from_armature(ref)  # its own DataPose mapping, the rest detected
            ref_model = BodyModel(ref_skeleton, resolve_mapping(ref_skeleton, _stored_mapping(ref)))
        except (MappingError, ValueError) as e:
            raise DataPoseError(f"reference {ref.name}: {e}; map its roles (select it, DataPose > Mapping)"
                                if isinstance(e, MappingError) else f"reference {ref.name}: {e}") from None
        motion = convert.motion_from_armature(ref, scene=scene, frames=range(start, end + 1),
                                              skeleton=ref_skeleton)
        _REFERENCE_CACHE.clear()
        _REFERENCE_CACHE[key] = retarget(motion, ref_model, model).q
    return _REFERENCE_CACHE[key], start


def _character_key(obj) -> tuple:
    """Changes when the armature's object transform or rest pose (bone heads, tails, rolls) change."""
    bones = obj.data.bones
    rest = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", rest)
    tails = np.empty(len(bones) * 3, dtype=np.float32)
    bones.foreach_get("tail_local", tails)
    return (obj.name, len(bones), hash(rest.tobytes() + tails.tobytes()),
            tuple(np.round(np.array(obj.matrix_world), 6).ravel()))


# --- targets -------------------------------------------------------------------------------------

def keyframe_frames(obj, scene, *, source: str = "AUTO") -> list[int]:
    """Frames where the armature's own action has keys ("KEYS"), the scene markers ("MARKERS"),
    or keys else markers ("AUTO")."""
    props = obj.datapose
    frames: list[int] = []
    if source in ("AUTO", "KEYS"):
        adt = obj.animation_data
        act = adt.action if adt else None
        if act is not None and act.get(convert.GENERATED_KEY) and props.has_original:
            # our own baked action is showing: the keyframes are those of the user's action
            original = props.original_action
            frames = _action_frames(original, props.original_slot) if original else []
        else:
            frames = convert.action_key_frames(obj)
    if source == "MARKERS" or (source == "AUTO" and not frames):
        frames = sorted({m.frame for m in scene.timeline_markers})
    return frames


def _action_frames(action, slot_identifier: str) -> list[int]:
    slot = None
    if convert.is_slotted(action):
        slot = next((s for s in action.slots if s.identifier == slot_identifier), None)
    frames = set()
    for fc in convert.action_fcurves(action, slot):
        frames.update(int(np.rint(k.co[0])) for k in fc.keyframe_points)
    return sorted(frames)


def setup_targets(context, obj, *, source: str = "AUTO", report=_no_report) -> dict:
    """Keyframes from the armature's keys (or markers) and four target empties keyed there.

    Empties ``<armature>_left_hand`` etc. are created at the wrists/ankles of
    each keyframe, or reused (the props' or same-named ones): a reused empty
    keeps its existing keys and only gets keys at keyframes it lacks.
    Returns effector -> empty.
    """
    import bpy

    require_armature(obj)
    scene = context.scene
    mapping = resolve(obj)
    frames = keyframe_frames(obj, scene, source=source)
    if len(frames) < 2:
        where = {"KEYS": "the armature's action", "MARKERS": "the scene's markers"}.get(
            source, "the armature's action or the scene's markers")
        raise DataPoseError(f"at least 2 keyframes are needed, found {len(frames)} in {where}: "
                            "key the armature at two or more frames or add timeline markers")
    props = obj.datapose
    model = _model(obj, mapping)
    size = 0.06 * model.leg_length
    empties = {}
    for e in EFFECTORS:
        name = f"{obj.name}_{e}"
        ob = getattr(props, e) or bpy.data.objects.get(name)
        if ob is not None and ob.type != 'EMPTY':
            ob = None
        if ob is None:
            ob = bpy.data.objects.new(name, None)
            ob.empty_display_type = 'SPHERE' if e.endswith("hand") else 'CUBE'
            ob.empty_display_size = size
        if ob.name not in scene.objects:
            scene.collection.objects.link(ob)
        empties[e] = ob
    keyed = {e: set(convert.action_key_frames(ob)) for e, ob in empties.items()}
    current = scene.frame_current
    try:
        for f in frames:
            scene.frame_set(f)
            heads = convert.effector_world_positions(obj, mapping)
            for e, ob in empties.items():
                if f in keyed[e]:
                    continue
                ob.matrix_world.translation = heads[e]
                ob.keyframe_insert("location", frame=f)
    finally:
        scene.frame_set(current)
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


# --- the problem ---------------------------------------------------------------------------------

def _options(props, scene) -> Options:
    settings = Settings(upper=props.candidates, swivels=props.swivels, k_best=props.k_best,
                        solver="qlearning" if props.solver == 'QLEARNING' else "dp")
    sigma = "estimated" if props.sigma_mode == 'ESTIMATED' else float(props.sigma)
    return Options(mu="estimated" if props.use_mu else "zero", sigma=sigma, sigma_c=float(props.sigma),
                   metres_per_unit=float(scene.unit_settings.scale_length), settings=settings)


def read_problem(context, obj, *, use_reference: bool | None = None, fixed_reference_frames: bool = True
                 ) -> Problem:
    """Validate the setup and read it into core terms (nothing is changed).

    ``use_reference`` overrides the μ setting's need for the reference;
    ``fixed_reference_frames`` False ignores the keyframes' fixed reference frames.
    """
    require_armature(obj)
    scene = context.scene
    props = obj.datapose
    mapping, model = _cached_model(obj)
    frames = [k.frame for k in props.keyframes]
    if len(frames) < 2:
        raise DataPoseError(f"at least 2 keyframes are needed, {obj.name} has {len(frames)}: "
                            "run Setup Targets (keys or markers at two or more frames)")
    if len(set(frames)) != len(frames) or frames != sorted(frames):
        raise DataPoseError(f"keyframes must be distinct and increasing, got {frames}")
    in_scene = _scene_objects(scene)
    missing = [e for e in EFFECTORS if getattr(props, e) is None or getattr(props, e).name not in in_scene]
    if missing:
        raise DataPoseError("missing target empt" + ("ies" if len(missing) > 1 else "y") + " for "
                            + ", ".join(missing) + ": run Setup Targets or pick an empty for each")
    reference_q, start = None, 0
    if props.use_mu if use_reference is None else use_reference:
        if props.reference is None:
            raise DataPoseError("no reference: import a BVH or pick an armature with an action as the "
                                "reference (or turn off Learn From Reference)")
        reference_q, start = _reference_motion(obj, props.reference, model, scene)
    refs = []
    for k in props.keyframes:
        r = None
        if k.use_reference_frame and fixed_reference_frames and reference_q is not None:
            r = k.reference_frame - start
            if not 0 <= r < len(reference_q):
                raise DataPoseError(f"keyframe {k.frame}: reference frame {k.reference_frame} is outside the "
                                    f"reference action ({start}-{start + len(reference_q) - 1})")
        refs.append(r)
    keys = convert.keyframes_from_empties(props.empties(), frames, scene=scene, reference_frames=refs)
    options = _options(props, scene)
    fingerprint = (tuple(sorted(mapping.items(), key=lambda kv: kv[0])), _character_key(obj),
                   None if reference_q is None else _reference_key(props.reference),
                   props.use_mu, props.sigma_mode, round(props.sigma, 6), props.candidates, props.swivels,
                   props.k_best, props.solver, tuple(frames), tuple(refs), options.metres_per_unit)
    return Problem(model, keys, reference_q, start, options, fingerprint)


def persist_targets(obj, scene) -> list[str]:
    """Key the target empties that were moved (not keyed) at the current frame, when it is a keyframe.

    A target dragged at a keyframe counts for generate; keying it there keeps
    the edit when the frame changes. Returns the names of the empties keyed.
    """
    frame = scene.frame_current
    if frame not in {k.frame for k in obj.datapose.keyframes}:
        return []
    keyed = []
    for ob in obj.datapose.empties().values():
        if not convert.object_fcurves(ob):
            continue
        if np.linalg.norm(convert._evaluate_location(ob, frame) - np.array(ob.location)) > 1e-7:
            ob.keyframe_insert("location", frame=frame)
            keyed.append(ob.name)
    return keyed


# --- bake ----------------------------------------------------------------------------------------

def _remember_original(obj) -> None:
    props = obj.datapose
    adt = obj.animation_data
    act = adt.action if adt else None
    if act is not None and act.get(convert.GENERATED_KEY):
        return
    props.original_action = act
    slot = getattr(adt, "action_slot", None) if adt else None
    props.original_slot = slot.identifier if slot is not None else ""
    props.has_original = True


def bake(context, obj, problem: Problem, result: Result) -> object:
    """Bake a result into ``<armature>_DataPose`` (rebuilt in place when it exists) and store the summary.

    A target the whole body cannot reach is baked at the closest reach: its
    keyframe's ``out_of_reach`` names it with the miss (the panel shows it in
    red) and the result's warnings say so.
    """
    import bpy

    props = obj.datapose
    _remember_original(obj)
    frames = [k.frame for k in problem.keyframes]
    if props.bake_every_frame:
        bake_frames, q, ipo = list(range(frames[0], frames[-1] + 1)), result.frames_q, "LINEAR"
    else:
        bake_frames, q, ipo = frames, result.keyframe_q, "BEZIER"
    name = f"{obj.name}_DataPose"
    action = props.result_action or bpy.data.actions.get(name)
    if action is not None and (not action.get(convert.GENERATED_KEY) or action == props.original_action):
        action = None  # never rebuild an action DataPose did not make
    action = convert.bake_action(obj, problem.model, q, bake_frames, name=name,
                                 interpolation=ipo, action=action)
    props.result_action = action
    entries = result.report["keyframes"]
    for k, entry in zip(props.keyframes, entries, strict=True):
        k.error_mm = max(entry["effector_error_mm"].values(), default=0.0)
        k.balance_inside = bool(entry["com_inside_support"])
        k.out_of_reach = ", ".join(f"{e} {mm:.1f} mm" for e, mm in entry["out_of_reach_mm"].items())
        if entry.get("reference_frame") is not None and problem.reference_q is not None:
            k.reference_frame = int(entry["reference_frame"]) + problem.reference_start
    props.max_error_mm = max((k.error_mm for k in props.keyframes), default=0.0)
    return action


# --- generate / regenerate -----------------------------------------------------------------------

def generate(context, obj, *, report=_no_report, progress=None) -> Result:
    """Read the targets, run the core and bake a new action. Raises DataPoseError on bad input."""
    step = progress or (lambda i, text: None)
    start = time.perf_counter()
    step(0, "DataPose: reading targets and reference")
    problem = read_problem(context, obj)
    step(1, "DataPose: learning the objective from the reference")
    try:
        generator = Generator(problem.model, problem.keyframes, problem.reference_q, problem.options)
        step(2, "DataPose: searching keyframe postures")
        result = generator.run()
    except ValueError as e:
        raise DataPoseError(str(e)) from None
    CACHE.pop(obj.name, None)
    step(3, "DataPose: baking the action")
    _bake_and_cache(context, obj, problem, generator, result, start, report,
                    lambda ms: f"generated {len(problem.keyframes)} keyframes in {ms:.0f} ms")
    return result


def _bake_and_cache(context, obj, problem: Problem, generator: Generator, result: Result, start: float,
                    report, status) -> None:
    """The end of a (re)generate: key the dragged targets, bake, show the best alternatives, cache the
    solver, and store and report the time (``status(ms)`` -> the status text)."""
    persist_targets(obj, context.scene)
    bake(context, obj, problem, result)
    for k in obj.datapose.keyframes:
        k.candidate, k.candidate_count = 0, 0
    CACHE[obj.name] = CacheEntry(problem.fingerprint, generator, problem)
    ms = (time.perf_counter() - start) * 1000
    obj.datapose.last_time_ms = ms
    obj.datapose.status = status(ms) + _reach_note(result)
    report("INFO", f"{obj.name}: {obj.datapose.status}, max effector error "
                   f"{result.report['max_effector_error_mm']:.3f} mm")
    _report_reach(obj, result, report)


def _reach_note(result: Result) -> str:
    """What the status adds when targets were baked at their closest reach ('' when all are met)."""
    count = sum(len(entry["out_of_reach_mm"]) for entry in result.report["keyframes"])
    return f"; {count} target{'s' if count > 1 else ''} out of reach (closest reach baked)" if count else ""


def _report_reach(obj, result: Result, report) -> None:
    """One warning per target out of reach: its keyframe, effector and miss (mm), from the core."""
    for w in result.warnings:
        report("WARNING", f"{obj.name}: {w}")


def regenerate(context, obj, *, report=_no_report, progress=None, tolerance: float = 1e-6) -> Result | None:
    """Re-learn after targets moved, re-using the cached solver; a full generate when the setup changed.

    Returns the new result (None when nothing moved). The time taken is
    stored in ``datapose.last_time_ms`` and reported.
    """
    start = time.perf_counter()
    entry = CACHE.get(obj.name)
    problem = read_problem(context, obj)
    if entry is None or entry.fingerprint != problem.fingerprint:
        result = generate(context, obj, report=report, progress=progress)
        report("INFO", f"{obj.name}: setup changed, generated from scratch")
        return result
    generator = entry.generator
    moved = _moved_targets(entry, problem, tolerance)
    if not moved:
        report("INFO", f"{obj.name}: no target moved")
        return None
    try:
        result = generator.move_targets(moved)  # one re-learn for all of them
    except ValueError as e:
        CACHE.pop(obj.name, None)
        raise DataPoseError(str(e)) from None
    problem.keyframes = generator.keyframes
    _bake_and_cache(context, obj, problem, generator, result, start, report,
                    lambda ms: f"regenerated {len(moved)} moved target(s) in {ms:.1f} ms")
    print(f"DataPose: {obj.name}: {obj.datapose.status}")
    return result


def current_keyframe(obj, scene) -> int:
    """Index of the keyframe at (or nearest to) the scene's current frame."""
    frames = [k.frame for k in obj.datapose.keyframes]
    if not frames:
        raise DataPoseError("no keyframes: run Setup Targets")
    return int(np.argmin([abs(f - scene.frame_current) for f in frames]))


def choose_candidate(context, obj, *, step: int = 1, report=_no_report) -> int:
    """Show the next (``step`` 1) or previous (-1) alternative posture at the current keyframe and re-bake.

    The alternatives are the core's k best sequences through different
    postures at that keyframe (index 0 = the best). Returns the new index.
    """

    require_armature(obj)
    problem = read_problem(context, obj)
    entry = CACHE.get(obj.name)
    if entry is None or entry.fingerprint != problem.fingerprint or _moved_targets(entry, problem):
        generate(context, obj, report=_no_report)
        entry = CACHE[obj.name]
    t = current_keyframe(obj, context.scene)
    generator = entry.generator
    count = len(generator.search.alternatives(t, obj.datapose.k_best))
    keys = obj.datapose.keyframes
    index = (keys[t].candidate + step) % count
    result = generator.alternative(t, index, obj.datapose.k_best)  # refined and interpolated
    bake(context, obj, entry.problem, result)
    for i, k in enumerate(keys):
        k.candidate, k.candidate_count = (index, count) if i == t else (0, 0)
    obj.datapose.status = f"keyframe {keys[t].frame}: alternative {index + 1} of {count}" + _reach_note(result)
    report("INFO", obj.datapose.status)
    _report_reach(obj, result, report)
    return index


def _moved_targets(entry: CacheEntry, problem: Problem, tolerance: float = 1e-6) -> list[tuple]:
    """The targets that differ from the cached solver's: ``[(t, effector, position, direction), ...]``."""
    moved = []
    for t, (old, new) in enumerate(zip(entry.generator.keyframes, problem.keyframes, strict=True)):
        for e, target in new.targets.items():
            if e not in old.targets or np.linalg.norm(old.targets[e].position - target.position) > tolerance:
                moved.append((t, e, target.position, target.direction))
    return moved


def suggest_reference_frames(context, obj, *, report=_no_report) -> list[int]:
    """Fill each keyframe's reference frame from the target layout (core.reference.suggest_reference_frames)."""
    props = obj.datapose
    require_armature(obj)
    if props.reference is None:
        raise DataPoseError("no reference: import a BVH or pick an armature with an action as the reference")
    problem = read_problem(context, obj, use_reference=True, fixed_reference_frames=False)
    frames = core_suggest(problem.model, problem.reference_q, problem.keyframes)
    for k, f in zip(props.keyframes, frames, strict=True):
        k.reference_frame = f + problem.reference_start
        k.use_reference_frame = True
    report("INFO", "reference frames: " + ", ".join(str(k.reference_frame) for k in props.keyframes))
    return [k.reference_frame for k in props.keyframes]


def restore_action(obj, *, report=_no_report) -> None:
    """Put the user's original action (and slot) back on the armature."""
    require_armature(obj)
    props = obj.datapose
    if not props.has_original:
        raise DataPoseError(f"{obj.name}: nothing to restore (DataPose has not baked an action yet)")
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = props.original_action
    if props.original_action is not None and hasattr(adt, "action_slot"):
        slot = next((s for s in props.original_action.slots if s.identifier == props.original_slot), None)
        if slot is not None:
            adt.action_slot = slot
    report("INFO", f"{obj.name}: restored action "
                   + (props.original_action.name if props.original_action else "(none)"))
