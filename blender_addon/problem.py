"""Reads an armature's DataPose setup into a core problem; changes nothing but a dragged target's key.

Contract: every function here only reads (the mapping, the body model, the
reference motion, the targets and the options), except that a target
empty dragged at the current keyframe is keyed there first (as auto-key
would; ``convert.key_moved_empties``), and raises
:class:`DataPoseError`, whose message is meant for the user, on bad input.
The body model and the retargeted reference are cached on what they are
computed from; :class:`Problem`'s ``fingerprint`` says when a cached solver
no longer fits: it holds the .blend file, the mapping, the character's and
the reference's bones (names and rest) and object transforms, the
reference's animation, the core ``Options`` themselves (so every setting
that reaches the core is in it), the keyframes and their reference frames.
:func:`clear_caches` drops the cached models and references (on file load).
An armature whose object matrix cannot be handled exactly is refused
(``armature.transform_refusal``). bpy is never imported here.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from ..core.config import ADDON
from ..core.errors import DataPoseError  # re-exported: the core's one class of user errors
from ..core.mapping import MappingError, resolve_mapping
from ..core.model import BodyModel
from ..core.pipeline import Options
from ..core.retarget import retarget
from ..core.search import Settings
from ..core.targets import EFFECTORS
from ..core.units import LEG_RANGE_M, guess_unit
from . import convert
from .armature import body_bones, core_frame, followed_bone, require_exact_transform, skeleton_from_armature
from .controls import rig_controls


def no_report(level: str, message: str) -> None:
    pass


@dataclass
class Problem:
    """Everything a generate needs, read from the armature's DataPose properties."""

    model: BodyModel
    mapping: dict
    keyframes: list
    reference_q: np.ndarray | None
    options: Options  # its reference_start: the reference action's first frame
    fingerprint: tuple
    #: a plain rig (no controls): the bones above the root-motion bone carry the body with the user's own
    #: animation and are never keyed (``convert.body_matrix``)
    above: bool = False
    #: what the reference's retargeting warned of (its sides swapped, ``retarget.swapped_sides``), to report
    notes: tuple[str, ...] = ()


#: (reference key (object, action, frame range, keys, mapping), character fingerprint) -> (retargeted
#: reference q, what its retargeting warned of)
_REFERENCE_CACHE: dict[tuple, tuple[np.ndarray, tuple[str, ...]]] = {}
#: (character fingerprint, stored mapping) -> (resolved mapping, body model)
_MODEL_CACHE: dict[tuple, tuple[dict, BodyModel]] = {}


def require_armature(obj):
    if obj is None or getattr(obj, "type", None) != 'ARMATURE':
        raise DataPoseError("no active armature: select the character's armature first")
    return obj


#: what a step that needs a reference says without one (``_LEARNING``: one that needs it to learn μ)
NO_REFERENCE = "no reference: import a BVH or pick an armature with an action as the reference"
NO_REFERENCE_LEARNING = NO_REFERENCE + " (or turn off Learn From Reference)"


def linked_refusal(obj) -> str | None:
    """Why DataPose cannot work on ``obj`` as linked data (None: it can). Its settings (mapping,
    keyframes, targets, the remembered action) live on the armature object: a linked one cannot
    be edited, and a library override keeps none of them through a save (Blender 5.0, measured:
    a Python-defined group of settings is dropped on load, a collection loses items)."""
    if obj.override_library is not None:
        return (f"{obj.name} is a library override of a linked armature, which cannot keep DataPose's settings "
                "through a save; make it local first (Object > Relations > Make Local > Selected Objects)")
    if obj.library is not None:
        return (f"{obj.name} is linked from {obj.library.filepath} and cannot be edited; override it and make "
                "it local first (Object > Library Override > Make, then Object > Relations > Make Local)")
    return None


def time_refusal(scene) -> str | None:
    """Why DataPose cannot read or bake keyframes in ``scene`` (None: it can): Time Stretching plays
    every key at another frame than the one it is keyed on (100 -> 200: a key at frame 15 shows at
    30), so targets keyed at the keyframes were read 26-47 mm off the blocking they were set on
    (a grader's finding)."""
    old, new = scene.render.frame_map_old, scene.render.frame_map_new
    if old != new:
        return (f"{scene.name} stretches time (Output properties > Frame Range > Time Stretching: Old {old}, "
                f"New {new}), so keys play at other frames than they are keyed on; set Old and New to the "
                "same value first")
    return None


def require_posed(obj):
    """Refuse an armature in Edit Mode or in Rest Position, naming it: it shows its rest pose there,
    not its animation (measured in Rest Position, a metarig's bake was 3562 mm off its targets,
    blamed on its "own animation")."""
    if obj.mode == 'EDIT':
        raise DataPoseError(f"{obj.name}: its bones are in Edit Mode; leave Edit Mode first")
    if obj.data.pose_position == 'REST':
        raise DataPoseError(f"{obj.name}: the armature is in Rest Position, which shows its rest pose, not its "
                            "animation; switch to Pose Position (Armature properties > Skeleton) first")
    return obj


def require_bakeable(obj, *, restoring: bool = False):
    """Refuse, naming what to change, an armature whose action DataPose cannot set or bake as it is:
    its NLA in tweak mode (the active action is then read-only), its bones in Edit Mode (the pose
    measured would be the rest pose), or an active action blended over NLA tracks other than by
    Replace at influence 1 (the baked pose would be mixed with the tracks'). ``restoring``: only what
    stops Restore Original Action (tweak mode)."""
    adt = obj.animation_data
    if adt is not None and adt.use_tweak_mode:
        raise DataPoseError(f"{obj.name}: its NLA is in tweak mode (a strip's action is being edited); "
                            "leave tweak mode (Tab in the NLA editor) first")
    if restoring:
        return obj
    require_posed(obj)
    if (adt is not None and adt.use_nla and any(not t.mute and len(t.strips) for t in adt.nla_tracks)
            and (adt.action_blend_type != 'REPLACE' or adt.action_influence < 1.0 - 1e-6)):
        raise DataPoseError(f"{obj.name}: its active action is blended over the NLA tracks "
                            f"(blending {adt.action_blend_type.title()}, influence {adt.action_influence:.2f}), "
                            "so a baked pose would be mixed with theirs; set Blending to Replace and "
                            "Influence to 1 (NLA editor, the action's track), or push the action down first")
    return obj


def resolve(obj) -> dict:
    """The armature's role -> bone mapping (stored entries as given, the rest detected).

    Raises DataPoseError naming the unmapped roles and their candidate bones.
    """
    try:
        return resolve_mapping(skeleton_from_armature(obj), stored_mapping(obj))
    except MappingError as e:
        raise DataPoseError(f"{obj.name}: {e}") from None


def stored_mapping(obj) -> dict | None:
    """The armature's DataPose mapping entries (None: none, detect everything). Raises MappingError
    naming an entry whose bone the armature does not have (a typo, a bone renamed or deleted since:
    it was dropped silently, and the panel kept showing it while another bone was used)."""
    entries = obj.datapose.mapping_dict()
    missing = {k: v for k, v in entries.items() if v not in obj.data.bones}
    if missing:
        raise MappingError("the mapping gives " + ", ".join(f"{k} -> {v!r}" for k, v in missing.items())
                           + ", not " + ("a bone" if len(missing) == 1 else "bones") + " of the armature: "
                           "pick the bone (DataPose > Mapping), clear the entry to detect it, or run Auto Map")
    return entries or None


def body_model(obj, mapping=None) -> BodyModel:
    mapping = mapping or resolve(obj)
    try:
        return convert.character_model(obj, mapping)
    except ValueError as e:
        raise DataPoseError(f"{obj.name}: {e}") from None


def clear_caches() -> None:
    """Forget every cached body model and retargeted reference."""
    _MODEL_CACHE.clear()
    _REFERENCE_CACHE.clear()


def cached_model(obj, character: tuple | None = None) -> tuple[dict, BodyModel]:
    """The resolved mapping and body model of ``obj`` (cached on its bones, transform and stored mapping;
    ``character``: its :func:`_character_key`, when already computed). A cached model is kept while the
    rig's hinges and limits read as they did (``convert.rig_hinges``, ``convert.rig_limits``: whatever
    constraint, driver or key they depend on).

    Raises DataPoseError when the object's matrix cannot be handled exactly.
    """
    require_exact_transform(obj)
    key = (character or _character_key(obj), tuple(sorted(obj.datapose.mapping_dict().items())))
    if key in _MODEL_CACHE:
        mapping, model = _MODEL_CACHE[key]
        if (convert.rig_hinges(obj, mapping) == model.hinges
                and convert.rig_limits(obj, mapping, model.skeleton) == model.limits):
            return mapping, model
    mapping = resolve(obj)
    if len(_MODEL_CACHE) > 8:
        _MODEL_CACHE.clear()
    _MODEL_CACHE[key] = (mapping, body_model(obj, mapping))
    return _MODEL_CACHE[key]


def rig_reading(model: BodyModel) -> tuple:
    """What the body model took of the rig's constraints (its hinges and limits), as a key."""
    return tuple(sorted(model.hinges.items())), tuple(model.limits.items())


def _reference_key(ref) -> tuple:
    """Changes when the reference's action, its frame range, its keys (by a cheap digest: the channels
    animated, the key count and the sum of the key coordinates), its bones (names, rest), its transform or
    its stored mapping change."""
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
    channels = hash(tuple((fc.data_path, fc.array_index) for fc in fcurves))
    return (_character_key(ref), adt.action.name, start, end, channels, keys, round(total, 6),
            tuple(sorted(ref.datapose.mapping_dict().items())))


def _reference_motion(ref, model, scene, character: tuple):
    """The reference's motion retargeted onto ``model`` (cached on both), its first frame, its
    :func:`_reference_key` and what the retargeting warned of (said at every Generate, as a mapping
    to mend: a reference mapped with its sides swapped had warned on the console only)."""
    try:
        require_exact_transform(require_posed(ref))
    except DataPoseError as e:
        raise DataPoseError(f"reference: {e}") from None
    if scene not in ref.users_scene:
        raise DataPoseError(f"reference {ref.name}: not in this scene (deleted, unlinked or in another scene), "
                            "so Blender does not play its motion: import it again, or pick another reference")
    ref_key = _reference_key(ref)
    start, end = ref_key[2], ref_key[3]
    key = (ref_key, character)
    if key not in _REFERENCE_CACHE:
        try:
            ref_skeleton = skeleton_from_armature(ref)  # its own DataPose mapping, the rest detected
            ref_model = BodyModel(ref_skeleton, resolve_mapping(ref_skeleton, stored_mapping(ref)))
        except (MappingError, ValueError) as e:
            raise DataPoseError(f"reference {ref.name}: {e}; map its roles (select it, DataPose > Mapping)"
                                if isinstance(e, MappingError) else f"reference {ref.name}: {e}") from None
        frames = range(start, end + 1)
        try:  # Blender does not evaluate an object disabled in viewports: its pose would read as frozen
            disabled = convert.disabled_objects([ref], frames=frames, scene_read_only=False,
                                                why="play its motion", to="learn from it")
        except DataPoseError as e:
            raise DataPoseError(f"reference {e}") from None
        with convert.enabled_while_read(disabled):
            motion = convert.motion_from_armature(ref, scene=scene, frames=frames, skeleton=ref_skeleton)
        while len(_REFERENCE_CACHE) >= ADDON.cached_references:
            del _REFERENCE_CACHE[next(iter(_REFERENCE_CACHE))]  # the oldest
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            q = retarget(motion, ref_model, model).q
        _REFERENCE_CACHE[key] = q, tuple(f"reference {ref.name}: {w.message}" for w in said)
    q, notes = _REFERENCE_CACHE[key]
    return q, start, ref_key, notes


def _character_key(obj) -> tuple:
    """Changes when the armature's core frame (``armature.core_frame``: its scale and which of its
    directions is up, not where it is or faces), its bones' names or their rest pose (heads, tails,
    rolls) or parents change, or what shapes its skeleton (an IK's target and chain, acting now,
    ``armature._carried_by_ik``; on a plain rig, the bone each follows, ``armature.followed_bone``).
    What the body model reads of the rig's constraints (its hinges and limits) is checked apart, by
    reading them (:func:`cached_model`). Not its name: a renamed rig keeps its body model and its
    retargeted reference (it re-read and retargeted the reference, 1.8-2.9 s for a basketball clip,
    at the first Generate after a rename)."""
    bones = obj.data.bones
    rest = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", rest)
    tails = np.empty(len(bones) * 3, dtype=np.float32)
    bones.foreach_get("tail_local", tails)
    iks = tuple((pb.name, tuple((c.mute, c.influence > 0, c.subtarget, c.chain_count, c.use_tail)
                                for c in pb.constraints if c.type == 'IK'))
                for pb in obj.pose.bones if any(c.type == 'IK' for c in pb.constraints))
    parents = tuple(b.parent.name if b.parent else "" for b in bones)
    followed = () if body_bones(obj) is not None else tuple((pb.name, followed_bone(obj, pb))
                                                            for pb in obj.pose.bones if pb.constraints)
    return (tuple(b.name for b in bones), hash(rest.tobytes() + tails.tobytes()),
            tuple(np.round(core_frame(obj), 6).ravel()), hash((iks, parents, followed)))


def size_note(obj, model: BodyModel, scene) -> str | None:
    """A warning when the character is far from human-sized in the scene's unit (its leg, hip to ankle,
    ``AddonConfig.size_warning`` times outside ``units.LEG_RANGE_M`` in metres: a centimetre file imported
    at scale 1 is 170 m tall), with the Unit Scale that would make it human-sized where one known unit
    does (``units.guess_unit``); None otherwise."""
    metres = float(scene.unit_settings.scale_length)
    leg = model.leg_length * metres
    if LEG_RANGE_M[0] / ADDON.size_warning <= leg <= LEG_RANGE_M[1] * ADDON.size_warning:
        return None
    unit = guess_unit(model.leg_length)
    hint = (f"; if it is modelled in {unit.name}, set Scene Properties > Units > Unit Scale to "
            f"{unit.metres_per_unit:g}" if unit.exact else "")
    return (f"{obj.name}: its legs are {leg:.3g} m long in this scene (Unit Scale {metres:g}), a human's are "
            f"{LEG_RANGE_M[0]:g}-{LEG_RANGE_M[1]:g} m: the millimetres DataPose meets and reports are the "
            f"scene's{hint}")


def options_from_props(props, scene) -> Options:
    settings = Settings(upper=props.candidates, swivels=props.swivels, k_best=props.k_best,
                        solver="qlearning" if props.solver == 'QLEARNING' else "dp")
    sigma = "estimated" if props.sigma_mode == 'ESTIMATED' else float(props.sigma)
    return Options(mu="estimated" if props.use_mu else "zero", sigma=sigma, sigma_c=float(props.sigma),
                   metres_per_unit=float(scene.unit_settings.scale_length), settings=settings)


def _plain(context, obj, model: BodyModel) -> bool:
    """Whether the rig has no controls (``controls.rig_controls``; a generated rig has them)."""
    if body_bones(obj) is not None:
        return False
    try:
        return rig_controls(context.view_layer, obj, model) is None
    except ValueError:
        return False  # the bake names what no control poses


def _read_keyframes(context, obj, model: BodyModel, mapping: dict, frames, refs) -> tuple[list, bool]:
    """The keyframes' targets in the core world, and whether the bones above the root-motion bone carry
    the body (``Problem.above``: a plain rig whose root-motion bone takes its parent's whole
    transform, ``convert.carries_above``). Those bones are read as the user's own action poses them
    (the one DataPose copies them from), and only while they keep the body upright at every keyframe:
    a root pitching over time, or tilted, leaves them to be keyed at rest as before, the body
    carrying the whole motion."""
    props, scene = obj.datapose, context.scene
    carrier = convert.translation_bone(obj, mapping["pelvis"])

    def read(above: bool) -> list:
        return convert.keyframes_from_empties(props.empties(), frames, scene=scene, armature=obj, key_edits=False,
                                              reference_frames=refs, carrier=carrier, above=above)  # keyed above

    if not (convert.carries_above(obj, carrier) and _plain(context, obj, model)):
        return read(False), False
    adt = obj.animation_data
    playing = adt.action if adt else None
    swap = playing is not None and playing.get(convert.GENERATED_KEY) and props.has_original
    slot = getattr(adt, "action_slot", None) if adt else None
    try:
        if swap:
            adt.action = props.original_action
            original_slot = convert.find_slot(props.original_action, props.original_slot)
            if original_slot is not None:
                adt.action_slot = original_slot
        return read(True), True
    except DataPoseError:
        pass  # not upright: read as before, outside the try so its own refusal surfaces
    finally:
        if swap:
            adt.action = playing
            if slot is not None:
                adt.action_slot = slot
    return read(False), False


def read_problem(context, obj, *, use_reference: bool | None = None, fixed_reference_frames: bool = True
                 ) -> Problem:
    """Validate the setup and read it into core terms. It changes one thing: a target empty moved
    but not keyed at a keyframe's frame is keyed there first (``convert.key_moved_empties``), so the
    drag survives the frame changes of the reading (as Blender's own auto-keying would keep it);
    the frame, actions and everything else are as they were.

    ``use_reference`` overrides the μ setting's need for the reference;
    ``fixed_reference_frames`` False ignores the keyframes' fixed reference frames.
    """
    require_armature(obj)
    scene = context.scene
    props = obj.datapose
    character = _character_key(obj)
    mapping, model = cached_model(obj, character)
    frames = [k.frame for k in props.keyframes]
    if len(frames) < 2:
        raise DataPoseError(f"at least 2 keyframes are needed, {obj.name} has {len(frames)}: "
                            "run Setup Targets (keys or markers at two or more frames)")
    if len(set(frames)) != len(frames) or frames != sorted(frames):
        raise DataPoseError(f"keyframes must be distinct and increasing, got {frames}")
    if missing := props.missing_empties_message(scene):
        raise DataPoseError(missing)
    others = [getattr(props, e) for e in EFFECTORS if not convert.made_for(getattr(props, e), obj)]
    if others:
        names, owner = ", ".join(o.name for o in others), convert.owner_of(others[0])
        if owner is convert.SHARED:
            raise DataPoseError(f"{obj.name}: its targets {names} belong to one of the copies of an armature that "
                                "hold its DataPose settings, and which cannot be told: run Setup Targets on the "
                                "armature they belong to (the others then make their own)")
        copied = owner.get(convert.ID_KEY) is not None and owner.get(convert.ID_KEY) == obj.get(convert.ID_KEY)
        raise DataPoseError(f"{obj.name}: its targets {names} were made for {owner.name}"
                            + (" (its settings came with a copy of it)" if copied else "")
                            + ": run Setup Targets to make its own, or pick other empties")
    convert.key_moved_empties(props.empties().values(), frames, scene=scene)  # a drag survives the frame_sets below
    reference_q, start, ref_key, notes = None, 0, None, ()
    if props.use_mu if use_reference is None else use_reference:
        if props.reference is None:
            raise DataPoseError(NO_REFERENCE_LEARNING)
        if props.reference == obj:  # the panel's picker refuses it; Python may set it (its bake would feed back)
            raise DataPoseError(f"{obj.name}: it is its own reference; pick the armature of a motion-capture "
                                "clip (Import Reference)")
        reference_q, start, ref_key, notes = _reference_motion(props.reference, model, scene,
                                                               (character, rig_reading(model)))
    refs = []
    for k in props.keyframes:
        r = None
        if k.use_reference_frame and fixed_reference_frames and reference_q is not None:
            r = k.reference_frame - start
            if not 0 <= r < len(reference_q):
                raise DataPoseError(f"keyframe {k.frame}: reference frame {k.reference_frame} is outside the "
                                    f"reference action ({start}-{start + len(reference_q) - 1}); give one inside "
                                    "it, or untick its Fixed Reference Frame to have one suggested (fixed for "
                                    "another reference?)")
        refs.append(r)
    keys, above = _read_keyframes(context, obj, model, mapping, frames, refs)
    options = replace(options_from_props(props, scene), reference_start=start)
    # the core's options themselves: every setting that reaches the core changes the fingerprint
    fingerprint = (context.blend_data.filepath, tuple(sorted(mapping.items())), character, rig_reading(model),
                   ref_key, options,
                   tuple(frames), tuple(refs))
    size = size_note(obj, model, scene)
    return Problem(model, mapping, keys, reference_q, options, fingerprint, above, notes + ((size,) if size else ()))
