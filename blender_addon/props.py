"""DataPose properties, stored on the armature object as ``armature_object.datapose``.

Everything here is saved in the .blend: the role -> bone mapping, the four
target empties, the reference armature, the keyframes (frame, reference
frame, chosen candidate), the settings, the last result's summary (marked
stale when a later run fails) and the user's own action (so one click
restores it). The one machine setting, the solver's BLAS threads, is an
add-on preference (``DATAPOSE_AP_preferences``), saved with the user's
preferences instead.
"""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..core.config import LIMITS
from ..core.pipeline import Options
from ..core.search import Settings
from ..core.targets import EFFECTORS


def _is_reference(self, obj) -> bool:
    return obj.type == 'ARMATURE' and obj != self.id_data


def _is_empty(_self, obj) -> bool:
    return obj.type == 'EMPTY'


def _go_to_keyframe(self, context) -> None:
    """Selecting a keyframe in the list goes to its frame."""
    if 0 <= self.active_keyframe < len(self.keyframes):
        context.scene.frame_current = self.keyframes[self.active_keyframe].frame


class DATAPOSE_PG_role(bpy.types.PropertyGroup):
    """One role -> bone entry of the mapping (``bone`` empty: unmapped)."""

    role: StringProperty(name="Role")
    bone: StringProperty(name="Bone", description="Bone playing this role (empty: not mapped)")
    optional: BoolProperty(name="Optional", description="The body model works without this role")
    candidates: StringProperty(name="Candidates", description="Bones that might play this role")


class DATAPOSE_PG_keyframe(bpy.types.PropertyGroup):
    frame: IntProperty(name="Frame", description="Scene frame of the keyframe")
    use_reference_frame: BoolProperty(
        name="Fixed Reference Frame",
        description="Use this reference frame (else one is chosen automatically when generating)")
    reference_frame: IntProperty(name="Reference Frame",
                                 description="Frame of the reference armature's action this keyframe resembles")
    candidate: IntProperty(name="Candidate", min=0, description="Alternative posture shown (0 = the best)")
    candidate_count: IntProperty(name="Alternatives", min=0,
                                 description="Alternatives found at this keyframe (0: not browsed yet)")
    # result summary (filled by Generate)
    error_mm: FloatProperty(name="Effector Error", description="Largest hand/foot target miss (mm)")
    balance_inside: BoolProperty(name="Balanced",
                                 description="Centre of mass inside the support polygon of the supporting feet")
    out_of_reach: StringProperty(name="Out of Reach",
                                 description="Targets the whole body cannot reach at this keyframe, with their "
                                             "miss (the closest reach is baked); empty when every target is met")


class DATAPOSE_PG_settings(bpy.types.PropertyGroup):
    """The armature's DataPose setup (``armature_object.datapose``)."""

    mapping: CollectionProperty(type=DATAPOSE_PG_role)
    left_hand: PointerProperty(type=bpy.types.Object, name="Left Hand", poll=_is_empty,
                               description="Empty the left wrist (head of the hand bone) reaches")
    right_hand: PointerProperty(type=bpy.types.Object, name="Right Hand", poll=_is_empty,
                                description="Empty the right wrist (head of the hand bone) reaches")
    left_foot: PointerProperty(type=bpy.types.Object, name="Left Foot", poll=_is_empty,
                               description="Empty the left ankle (head of the foot bone) reaches")
    right_foot: PointerProperty(type=bpy.types.Object, name="Right Foot", poll=_is_empty,
                                description="Empty the right ankle (head of the foot bone) reaches")
    reference: PointerProperty(type=bpy.types.Object, name="Reference", poll=_is_reference,
                               description="Armature with a motion-capture action of a similar motion")
    keyframes: CollectionProperty(type=DATAPOSE_PG_keyframe)
    active_keyframe: IntProperty(name="Active Keyframe", min=0, update=_go_to_keyframe,
                                 description="Keyframe selected in the list (selecting one goes to its frame)")

    use_mu: BoolProperty(name="Learn From Reference (μ)", default=Options().mu == "estimated",
                         description="Estimate the natural posture μ from the reference (off: μ = 0, the "
                                     "paper's baseline)")
    sigma_mode: EnumProperty(name="σ", default=Options().sigma.upper(), items=(
        ('ESTIMATED', "Estimated", ("Per-joint σ estimated from the reference's variation (with Learn From "
                                    "Reference off no reference is read: σ Value for every joint)")),
        ('CONSTANT', "Constant", "The same σ for every joint"),
    ))
    sigma: FloatProperty(name="σ Value", default=Options().sigma_c, min=LIMITS.sigma[0], max=LIMITS.sigma[1],
                         soft_min=0.01, soft_max=3.0, subtype='ANGLE',
                         description="Constant σ, or the mean σ when estimated")
    candidates: IntProperty(name="Candidates", default=Settings().upper, min=2, max=256,
                            description="Upper-body posture candidates per keyframe")
    swivels: IntProperty(name="Swivels", default=Settings().swivels, min=1, max=64,
                         description="Elbow/knee swivel candidates per targeted limb")
    k_best: IntProperty(name="Alternatives", default=Settings().k_best, min=1, max=16,
                        description="Alternatives kept per keyframe for browsing")
    solver: EnumProperty(name="Solver", default=Settings().solver.upper(), items=(
        ('DP', "Value Iteration", "Exact dynamic programming over the keyframe chain"),
        ('QLEARNING', "Q-Learning", "Reinforcement learning, as in the paper"),
    ))
    bake_every_frame: BoolProperty(name="Bake Every Frame", default=False,
                                   description="Key every frame between the keyframes (else only the keyframes, "
                                               "Bezier)")
    live: BoolProperty(name="Live", default=False,
                       description="Regenerate when a target empty moves")

    original_action: PointerProperty(type=bpy.types.Action, name="Original Action",
                                     description="The action the armature had before DataPose baked one")
    original_slot: StringProperty(name="Original Slot", description="Identifier of the original action's slot")
    has_original: BoolProperty(description="An original action (possibly none) is remembered")
    original_pose: StringProperty(name="Original Pose",
                                  description="The pose bones' bases and IK/FK switches before DataPose baked "
                                              "(JSON), put back by Restore for the channels the original "
                                              "action does not key")
    result_action: PointerProperty(type=bpy.types.Action, name="Generated Action")
    max_error_mm: FloatProperty(name="Max Effector Error")
    last_time_ms: FloatProperty(name="Last Run Time")
    status: StringProperty(name="Status")
    warnings: StringProperty(name="Warnings", description="The warnings of the run that baked the results shown, "
                                                          "one a line (the panel lists them: live runs have no report)")
    stale: BoolProperty(name="Stale Results",
                        description="The last run failed: the keyframe results are from an earlier run")

    def empties(self) -> dict:
        """effector -> target empty (set ones only)."""
        return {e: getattr(self, e) for e in EFFECTORS if getattr(self, e) is not None}

    def mapping_dict(self) -> dict:
        """role -> bone for mapped roles."""
        return {item.role: item.bone for item in self.mapping if item.bone}

    def unmapped_roles(self) -> list[str]:
        """Required roles of the stored mapping without a bone (none before Auto Map: all are detected)."""
        return [item.role for item in self.mapping if not item.bone and not item.optional]

    def scene_empties(self, scene) -> list:
        """The target empties set that are in ``scene``."""
        return [ob for ob in self.empties().values() if scene.objects.get(ob.name) is not None]

    def missing_empties(self, scene) -> list[str]:
        """Effectors without a target empty in ``scene``."""
        return [e for e in EFFECTORS if getattr(self, e) is None or scene.objects.get(getattr(self, e).name) is None]

    def missing_empties_message(self, scene) -> str | None:
        """The refusal for effectors without a target empty in ``scene`` (None: none missing)."""
        missing = self.missing_empties(scene)
        if not missing:
            return None
        return (f"{self.id_data.name}: no target empt{'ies' if len(missing) > 1 else 'y'} for {', '.join(missing)} "
                "(deleted, or not in this scene): run Setup Targets or pick an empty for each")

    def begin_run(self) -> None:
        """Start gathering a run's warnings (``note``); the panel keeps the last baked run's (``show_run``)."""
        _RUN_WARNINGS[self.id_data.name] = []

    def note(self, level: str, message: str) -> None:
        """Keep a warning of the current run, without the armature's name."""
        if level == 'WARNING':
            _RUN_WARNINGS.setdefault(self.id_data.name, []).append(message.removeprefix(f"{self.id_data.name}: "))

    def show_run(self) -> None:
        """The run baked: its warnings replace those the panel lists (a run that bakes nothing, a failed
        one, leaves the list of the results still baked)."""
        self.warnings = "\n".join(_RUN_WARNINGS.pop(self.id_data.name, []))

    def mark_failed(self, message: str) -> None:
        """Show a failed run in the status line and mark the keyframe results stale."""
        self.status = message
        self.stale = True


#: armature name -> the warnings of the run in progress (``DataPoseProperties.begin_run``)
_RUN_WARNINGS: dict[str, list[str]] = {}

#: the add-on's module name (``bl_ext.<repo>.datapose`` installed; ``datapose`` in tests), its preferences' key
ADDON = __package__.rpartition(".")[0]


class DATAPOSE_AP_preferences(bpy.types.AddonPreferences):
    """Edit > Preferences > Add-ons > DataPose."""

    bl_idname = ADDON

    solver_threads: IntProperty(
        name="Solver Threads", default=1, min=0, max=256,
        description="BLAS threads while DataPose solves (numpy's and scipy's; restored afterwards). Its "
                    "matrices are small, so threads only add overhead: 1 is fastest. 0 leaves the BLAS "
                    "library's own setting")

    def draw(self, _context):
        self.layout.prop(self, "solver_threads")


classes = (DATAPOSE_PG_role, DATAPOSE_PG_keyframe, DATAPOSE_PG_settings, DATAPOSE_AP_preferences)


def register_properties():
    bpy.types.Object.datapose = PointerProperty(type=DATAPOSE_PG_settings)


def unregister_properties():
    del bpy.types.Object.datapose
