"""DataPose operators (``bpy.ops.datapose.*``): a thin UI over :mod:`.setup`, :mod:`.solver` and :mod:`.bake`.

``poll`` refuses, with the reason as the poll message (the greyed-out
button's tooltip; in background mode the ``RuntimeError`` of the call),
what is cheap and certain to fail: no active armature, a linked or
library-overridden one (``problem.linked_refusal``), a scene that stretches time
(``problem.time_refusal``), required roles left
unmapped, an object transform DataPose cannot solve exactly
(``armature.transform_refusal``), fewer than 2 keyframes or a missing
target empty, no reference (Generate, Regenerate and the candidates need
one while Learn From Reference is on), nothing to restore. Everything else
is validated by those modules' functions, which raise ``DataPoseError``
before changing anything; the operator turns that (and ``MappingError``)
into a one-line ``self.report`` and returns ``{'CANCELLED'}``. Any other exception is a bug
and propagates, so Blender shows its traceback. A failed Generate,
Regenerate or candidate browse also shows in the status line and marks the
keyframe results stale. Targets the core cannot reach are baked at their
closest reach and reported as warnings (the operator still finishes).

Every message reported is also appended to :data:`REPORTS` (``(level,
message)``), which scripts and tests can read: in background mode ``bpy.ops``
raises ``RuntimeError`` for an ERROR report, but WARNING and INFO reports
only reach the console. In background mode a poll refusal is recorded there
too, as an ERROR (no buttons are drawn there, so only a call polls).

Undo: every operator here changes data (the mapping, the reference, the
targets and keyframes, the baked action), so each is one undo step
(``bl_options`` ``'UNDO'``, pushed by Blender when it finishes; a cancelled
one pushes none, nor do the operators it calls). Undo and redo drop the
solver cache (:mod:`.live`'s handlers): a Regenerate after an undo generates
from scratch rather than trust a solver whose bake the undo took back.

Live mode is :mod:`.live`.
"""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..core.mapping import MappingError
from . import bake, setup, solver
from .armature import transform_refusal
from .problem import (
    NO_REFERENCE,
    NO_REFERENCE_LEARNING,
    DataPoseError,
    linked_refusal,
    require_armature,
    time_refusal,
)

#: every (level, message) reported by a DataPose operator, oldest first (bounded)
REPORTS: list[tuple[str, str]] = []
_MAX_REPORTS = 200

#: what an operator's poll checks beyond an active armature (``requires``)
MAPPING, TARGETS, REFERENCE, ORIGINAL = "mapping", "targets", "reference", "original"
LEARNT = "reference if learning"  # the reference, when Learn From Reference is on


def record(level: str, message: str) -> None:
    """Append to ``REPORTS`` (bounded: the last ``_MAX_REPORTS``)."""
    REPORTS.append((level, message))
    del REPORTS[:-_MAX_REPORTS]


def _active_armature(context):
    obj = context.active_object if hasattr(context, "active_object") else None
    return obj if obj is not None and obj.type == 'ARMATURE' else None


class _Progress:
    """Window-manager progress and status text (when a window exists)."""

    def __init__(self, context, steps: int):
        self.wm = context.window_manager
        self.window = getattr(context, "window", None)
        self.workspace = getattr(context, "workspace", None)
        self.steps = steps

    def __enter__(self):
        if self.window is not None:
            self.wm.progress_begin(0, self.steps)
        return self

    def __call__(self, step: int, text: str) -> None:
        if self.window is not None:
            self.wm.progress_update(step)
        if self.workspace is not None:
            self.workspace.status_text_set(text)

    def __exit__(self, *exc):
        if self.window is not None:
            self.wm.progress_end()
        if self.workspace is not None:
            self.workspace.status_text_set(None)
        return False


def _refusal(obj, scene, requires) -> str | None:
    """Why an operator needing ``requires`` cannot run on the active ``obj`` (None: it can).

    Reads only the stored properties: poll runs on every redraw.
    """
    if obj is None:
        return "no active armature: select the character's armature first"
    if reason := linked_refusal(obj):
        return reason
    props = obj.datapose
    if MAPPING in requires and (reason := time_refusal(scene)):  # every step that reads or bakes keyframes
        return reason
    if MAPPING in requires and (roles := props.unmapped_roles()):
        return f"{obj.name}: cannot map roles: {', '.join(roles)} (pick their bones in Mapping)"
    if TARGETS in requires:
        if reason := transform_refusal(obj):
            return reason
        if len(props.keyframes) < 2:
            return f"at least 2 keyframes are needed, {obj.name} has {len(props.keyframes)}: run Setup Targets"
        if missing := props.missing_empties_message(scene):
            return missing
    if REFERENCE in requires and props.reference is None:
        return NO_REFERENCE
    if LEARNT in requires and props.use_mu and props.reference is None:
        return NO_REFERENCE_LEARNING
    if ORIGINAL in requires and not props.has_original:
        return f"{obj.name}: nothing to restore (DataPose has not baked an action yet)"
    return None


class _DataPoseOperator:
    bl_options = {'REGISTER', 'UNDO'}  # noqa: RUF012 (Blender's class convention); every one changes data

    #: what poll checks beyond an active armature (MAPPING, TARGETS, REFERENCE, LEARNT, ORIGINAL)
    requires = ()
    #: the operator bakes the keyframe results: a failure shows in the status line and marks them stale
    makes_results = False

    def say(self, level: str, message: str) -> None:
        record(level, message)
        self.report({level}, message)
        if self.makes_results and (obj := _active_armature(bpy.context)) is not None:
            obj.datapose.note(level, message)

    @classmethod
    def poll(cls, context):
        reason = _refusal(_active_armature(context), context.scene, cls.requires)
        if reason is None:
            return True
        cls.poll_message_set(reason)
        if bpy.app.background:
            record('ERROR', reason)
        return False

    def execute(self, context):
        obj = _active_armature(context)
        if self.makes_results and obj is not None:
            obj.datapose.begin_run()
        try:
            result = self.run(context) or {'FINISHED'}
        except (DataPoseError, MappingError) as e:
            self._failed(obj, str(e))
            self.say('ERROR', str(e))
            return {'CANCELLED'}
        except Exception as e:  # a bug: Blender shows the traceback
            self._failed(obj, f"{type(e).__name__}: {e}")
            raise
        if self.makes_results:
            obj.datapose.stale = False
        return result

    def _failed(self, obj, message: str) -> None:
        if self.makes_results and obj is not None:
            obj.datapose.mark_failed(f"{self.bl_label} failed: {message}")

    def armature(self, context):
        return require_armature(_active_armature(context))


class DATAPOSE_OT_auto_map(_DataPoseOperator, bpy.types.Operator):
    """Detect which bones are the pelvis, spine, hands, feet, ... of the active armature"""

    bl_idname = "datapose.auto_map"
    bl_label = "Auto Map"

    def run(self, context):
        missing = setup.auto_map(self.armature(context), report=self.say)
        return {'CANCELLED'} if missing else {'FINISHED'}


class DATAPOSE_OT_import_reference(_DataPoseOperator, bpy.types.Operator, ImportHelper):
    """Import a BVH motion (scaled to the character) as the reference, or use the picked reference armature"""

    bl_idname = "datapose.import_reference"
    bl_label = "Import Reference"

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={'HIDDEN'})
    filepath: StringProperty(name="File Path", subtype='FILE_PATH', default="")

    def run(self, context):
        obj = self.armature(context)
        if not self.filepath:
            ref = obj.datapose.reference
            if ref is None:
                raise DataPoseError("no BVH file given and no reference armature picked")
            if ref.animation_data is None or ref.animation_data.action is None:
                raise DataPoseError(f"reference {ref.name} has no action: pick an armature with a motion")
            self.say('INFO', f"reference: {ref.name}")
            return {'FINISHED'}
        setup.import_reference(context, obj, self.filepath, report=self.say)
        return {'FINISHED'}


class DATAPOSE_OT_setup_targets(_DataPoseOperator, bpy.types.Operator):
    """Keyframes at the armature's keys (or the scene's markers), with a target empty per hand and foot"""

    bl_idname = "datapose.setup_targets"
    bl_label = "Setup Targets"
    requires = (MAPPING,)

    source: EnumProperty(name="Keyframes From", default='AUTO', items=(
        ('AUTO', "Keys, Else Markers", "The armature's keyed frames; the scene's markers if it has none"),
        ('KEYS', "Keys", "The frames where the armature's action has keys"),
        ('MARKERS', "Markers", "The scene's timeline markers"),
    ))

    def run(self, context):
        setup.setup_targets(context, self.armature(context), source=self.source, report=self.say)


class DATAPOSE_OT_suggest_reference_frames(_DataPoseOperator, bpy.types.Operator):
    """Suggest, and fix, a reference frame for each keyframe whose frame is not fixed (target layout and timing)"""

    bl_idname = "datapose.suggest_reference_frames"
    bl_label = "Suggest Reference Frames"
    requires = (MAPPING, TARGETS, REFERENCE)

    def run(self, context):
        solver.suggest_reference_frames(context, self.armature(context), report=self.say)


class DATAPOSE_OT_generate(_DataPoseOperator, bpy.types.Operator):
    """Pose the whole body at every keyframe so the hands and feet meet their targets, into a new action"""

    bl_idname = "datapose.generate"
    bl_label = "Generate"
    requires = (MAPPING, TARGETS, LEARNT)
    makes_results = True

    def run(self, context):
        obj = self.armature(context)
        with _Progress(context, 4) as progress:
            solver.generate(context, obj, report=self.say, progress=progress)


class DATAPOSE_OT_regenerate(_DataPoseOperator, bpy.types.Operator):
    """Re-learn only what the moved targets touch (fast) and re-bake"""

    bl_idname = "datapose.regenerate"
    bl_label = "Regenerate"
    requires = (MAPPING, TARGETS, LEARNT)
    makes_results = True

    def run(self, context):
        obj = self.armature(context)
        with _Progress(context, 4) as progress:
            solver.regenerate(context, obj, report=self.say, progress=progress)


class _Candidate(_DataPoseOperator):
    requires = (MAPPING, TARGETS, LEARNT)
    makes_results = True
    step = 1

    def run(self, context):
        solver.choose_candidate(context, self.armature(context), step=self.step, report=self.say)


class DATAPOSE_OT_next_candidate(_Candidate, bpy.types.Operator):
    """Show the next alternative posture at the current keyframe"""

    bl_idname = "datapose.next_candidate"
    bl_label = "Next Candidate"


class DATAPOSE_OT_previous_candidate(_Candidate, bpy.types.Operator):
    """Show the previous alternative posture at the current keyframe"""

    bl_idname = "datapose.previous_candidate"
    bl_label = "Previous Candidate"
    step = -1


class DATAPOSE_OT_restore_action(_DataPoseOperator, bpy.types.Operator):
    """Put the original action back, and the pose the armature had before DataPose baked (the baked action is kept)"""

    bl_idname = "datapose.restore_action"
    bl_label = "Restore Original Action"
    requires = (ORIGINAL,)

    def run(self, context):
        bake.restore_action(self.armature(context), report=self.say)


classes = (
    DATAPOSE_OT_auto_map, DATAPOSE_OT_import_reference, DATAPOSE_OT_setup_targets,
    DATAPOSE_OT_suggest_reference_frames, DATAPOSE_OT_generate, DATAPOSE_OT_regenerate,
    DATAPOSE_OT_next_candidate, DATAPOSE_OT_previous_candidate, DATAPOSE_OT_restore_action,
)
