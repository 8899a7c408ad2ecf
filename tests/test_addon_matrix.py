"""Issue 8's rig matrix: the whole add-on workflow on every kind of rig, measured on the deforming bones.

Each cell runs the real operators (``bpy.ops.datapose.*``, no mocks): Auto Map
-> Import Reference (CMU 115_02, pick up a box) -> Setup Targets -> Generate ->
the left hand's empty dragged 10 cm (real) up at one keyframe, not keyed (the
add-on keys a target dragged at a keyframe when it regenerates:
``convert.key_moved_empties``) -> Regenerate. The rigs are built by
``tests/rigs.py``: Rigify's human metarig (plain, turned 90° and moved, and
×100 in a centimetre scene) and its basic human metarig (no fingers or face),
a hand-made IK rig made from it (IK constraints on the limbs, with and
without poles, their targets under one master bone), one with Limit
Rotation hinges on its elbows and knees, one with Limit Rotations on ball
joints (upper arms, a thigh, the chest) narrower than the model's limits, three whose bones follow a
control skeleton (Copy Transforms; Copy Location and Rotation on the limbs;
the deforming bones also flattened under one root; the control limbs IK chains), one whose bones do not
all inherit their parent's rotation (and whose root's location is not local), the metarig moving, turning and growing over
time (its object transform keyed, or carried by an animated parent) or
carried by a moving object (a Child Of on its root bone; also the IK rig, and
mounting: the influence keyed 0 -> 1; and a Rigify rig whose ``root`` rides), rigs made from a CMU BVH with Mixamo names (metres; centimetre bones in an
object scaled 0.01; FBX-like Y-up bones in an object turned +90° about X)
and with Unreal names (a ``root`` bone; one carrying root motion; an A-pose rest), a Mixamo rig in
centimetres in a centimetre scene, and Rigify-generated control rigs (FK and
IK from the human metarig, FK from the basic one).

What is checked, after Generate and after Regenerate, at every keyframe
(``scene.frame_set``, then the evaluated depsgraph): the world head of the
bone that DEFORMS the mesh for each hand/foot (the mapped bone itself on a
plain rig; ``DEF-hand.L`` etc. on a Rigify-generated rig, whose mapped
controls do not deform) is within 1 mm of its empty's evaluated world
position. Millimetres are real: one Blender unit is ``scale_length`` metres,
so a distance ``d`` in Blender units is ``d × scale_length × 1000`` mm and
1 mm is ``0.001 / scale_length`` units. In the centimetre scene
(``scale_length`` 0.01) 1 mm is 0.1 units and the 10 cm drag is 10 units;
in a metre scene with a rig whose object is scaled 0.01 (the FBX habit) the
world is still in metres (the scale is the object's, not the scene's), so
1 mm is 0.001 units there.

Each cell prints one table line (``pytest -s``; run without ``-n`` to see it)
and the module prints the whole table at its end. The second test keeps the
user's finger animation.

Speed: the defaults of every solver setting are kept (candidates, swivels,
k-best). The metarig blocking has 3 keyframes, the CMU-made rigs 4; the
Rigify rigs are generated from the metarig without its face (the face rig
is ~4.8 s of a ~5 s generate and moves no hand or foot).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from datapose.blender_addon import controls, convert, problem
from datapose.blender_addon.armature import followed_bone

from . import rigs
from .conftest import messages, run
from .test_addon_reach import EXPECTED

REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
EFFECTORS = ("left_hand", "right_hand", "left_foot", "right_foot")
TOLERANCE_MM = 1.0
DRAG_M = 0.10            # the drag, in real metres
METARIG_FRAMES = (1, 15, 30)

#: one line per cell run in this process: (cell, generate max mm, regenerate max mm, generate s, regenerate s)
RESULTS: list[tuple] = []


@dataclass(frozen=True)
class Cell:
    id: str
    build: Callable          # (bpy, request, shared_data) -> the armature, active, blocked
    frames: tuple            # the user's keyframes
    drag_frame: int          # where the left hand's empty is dragged
    naming: str = "metarig"  # the bone naming (for the expected mapping and the finger bone)
    deform: dict | None = None  # effector -> deforming bone (None: the mapped bone)
    marks: tuple = field(default=())
    off_balance: tuple = ()     # keyframes whose balance warning is known (reach is still checked)


def _metarig(bpy, request, shared_data):
    ob = request.getfixturevalue("metarig")
    rigs.metarig_blocking(bpy, ob)
    return ob


def _metarig_turned(bpy, request, shared_data):
    return rigs.metarig_turned(bpy, request.getfixturevalue("metarig"))


def _metarig_cm_scene(bpy, request, shared_data):
    return rigs.metarig_cm_scene(bpy, request.getfixturevalue("metarig"))


def _cmu(naming, variant):
    def build(bpy, request, shared_data):
        return rigs.cmu_rig(bpy, shared_data, naming, variant)
    return build


def _cmu_root_motion(bpy, request, shared_data):
    ob = rigs.cmu_rig(bpy, shared_data, "unreal", "root")
    rigs.root_motion(bpy, ob)
    return ob


def _metarig_ik(left="forearm"):
    def build(bpy, request, shared_data):
        return rigs.metarig_ik(bpy, request.getfixturevalue("metarig"), left)
    return build


def _metarig_copy_controls(flat, ik=False, follow="world"):
    def build(bpy, request, shared_data):
        return rigs.metarig_copy_controls(bpy, request.getfixturevalue("metarig"), flat=flat, ik=ik, follow=follow)
    return build


def _metarig_bone_settings(bpy, request, shared_data):
    return rigs.metarig_bone_settings(bpy, request.getfixturevalue("metarig"))


def _metarig_unread(kind):
    def build(bpy, request, shared_data):
        return rigs.metarig_unread_constraint(bpy, request.getfixturevalue("metarig"), kind)
    return build


def _metarig_hinged(bpy, request, shared_data):
    return rigs.metarig_hinged(bpy, request.getfixturevalue("metarig"))


def _metarig_limited(bpy, request, shared_data):
    return rigs.metarig_limited(bpy, request.getfixturevalue("metarig"))


def _metarig_travelling(parent):
    def build(bpy, request, shared_data):
        return rigs.metarig_travelling(bpy, request.getfixturevalue("metarig"), parent=parent)
    return build


def _metarig_on_bone(bpy, request, shared_data):
    return rigs.metarig_on_bone(bpy, request.getfixturevalue("metarig"))


def _metarig_on_path(bpy, request, shared_data):
    return rigs.metarig_on_path(bpy, request.getfixturevalue("metarig"))


def _metarig_carried(ik, mount=False):
    def build(bpy, request, shared_data):
        return rigs.metarig_carried(bpy, request.getfixturevalue("metarig"), ik=ik, mount=mount)
    return build


def _basic(bpy, request, shared_data):
    ob = request.getfixturevalue("basic_metarig")
    rigs.metarig_blocking(bpy, ob)
    return ob


def _rigify(ik, metarig="metarig", carried=False, limited=False):
    def build(bpy, request, shared_data):
        rig = rigs.rigify_generated(bpy, request.getfixturevalue(metarig), ik=ik)
        if carried:  # its master control rides; the torso follows it through constraints
            rigs.ride(bpy, rig, ["root"])
        if limited:
            rigs.rigify_limited(bpy, rig)
        return rig
    return build


CMU = {"frames": rigs.CMU_FRAMES, "drag_frame": rigs.CMU_FRAMES[1]}  # lowest reach: the hand goes 10 cm up
META = {"frames": METARIG_FRAMES, "drag_frame": METARIG_FRAMES[1]}
CELLS = (
    Cell("metarig", _metarig, **META),
    Cell("mixamo_m", _cmu("mixamo", "m"), naming="mixamo", **CMU),
    Cell("mixamo_cm_obj_scaled", _cmu("mixamo", "cm"), naming="mixamo", **CMU),
    Cell("mixamo_fbx_rotX90", _cmu("mixamo", "fbx"), naming="mixamo", **CMU),
    Cell("unreal_root", _cmu("unreal", "root"), naming="unreal", **CMU),
    Cell("unreal_apose", _cmu("unreal", "apose"), naming="unreal", **CMU),
    Cell("unreal_root_motion", _cmu_root_motion, naming="unreal", **CMU),
    Cell("metarig_turnedZ90_moved", _metarig_turned, **META),
    Cell("metarig_ik_constraints", _metarig_ik(), **META),
    Cell("metarig_ik_with_rotation", _metarig_ik("rotation"), **META),
    Cell("metarig_ik_on_the_hand", _metarig_ik("hand"), **META),
    Cell("metarig_limit_rotation_hinges", _metarig_hinged, **META),
    Cell("metarig_limit_rotation_balls", _metarig_limited, **META),
    Cell("metarig_damped_track_half", _metarig_unread("damped"), **META),
    Cell("metarig_damped_track_chest", _metarig_unread("chest"), **META),
    Cell("metarig_driven_spine", _metarig_unread("driver"), **META),
    Cell("metarig_copied_forearm", _metarig_unread("copy"), **META),
    Cell("metarig_no_inherit_rotation", _metarig_bone_settings, **META),
    Cell("metarig_copy_controls", _metarig_copy_controls(False), **META),
    Cell("metarig_copy_controls_flat", _metarig_copy_controls(True), **META),
    Cell("metarig_copy_controls_ik", _metarig_copy_controls(False, ik=True), **META),
    Cell("metarig_copy_rotation_controls", _metarig_copy_controls(False, follow="rotation"), **META),
    Cell("metarig_local_copy_controls", _metarig_copy_controls(False, follow="local"), **META),
    Cell("metarig_armature_bound_controls", _metarig_copy_controls(True, follow="armature"), **META),
    Cell("metarig_object_animated", _metarig_travelling(False), **META),
    Cell("metarig_parent_animated", _metarig_travelling(True), **META),
    Cell("metarig_parent_bone_animated", _metarig_on_bone, **META),
    Cell("metarig_follow_path_parent", _metarig_on_path, **META),
    Cell("metarig_carried_child_of", _metarig_carried(False), **META),
    Cell("metarig_ik_carried_child_of", _metarig_carried(True), **META),
    Cell("metarig_mounting_child_of", _metarig_carried(False, mount=True), **META),
    Cell("cm_scene_metarig", _metarig_cm_scene, **META),
    Cell("cm_scene_mixamo", _cmu("mixamo", "cm_scene"), naming="mixamo", **CMU),
    Cell("rigify_fk", _rigify(False), deform=rigs.RIGIFY_DEFORM, **META),
    Cell("rigify_ik", _rigify(True), deform=rigs.RIGIFY_DEFORM, **META),
    # keyframe 15 ended 5 mm off balance, keyframe 1 23 mm after the drag: the polish met the targets
    # from the searched posture (outside the limits by 44-62 deg) and stalled against the limits; the
    # balance solve after it (``refine``'s ``steady``) brings both 3 mm inside, so no warning is known
    Cell("rigify_fk_limited_controls", _rigify(False, limited=True), deform=rigs.RIGIFY_DEFORM, **META),
    Cell("rigify_carried_child_of", _rigify(False, carried=True), deform=rigs.RIGIFY_DEFORM, **META),
    Cell("basic_human", _basic, naming="basic", **META),
    Cell("rigify_basic_fk", _rigify(False, "basic_metarig"), naming="basic", deform=rigs.RIGIFY_DEFORM, **META),
)


def _params():
    return [pytest.param(c, id=c.id, marks=c.marks) for c in CELLS]


# --- measuring -----------------------------------------------------------------------------------

def mm_per_unit(bpy) -> float:
    """Real millimetres per Blender unit in this scene (its unit scale is metres per unit)."""
    return bpy.context.scene.unit_settings.scale_length * 1000.0


def deforming_bones(ob, cell: Cell) -> dict:
    return dict(cell.deform) if cell.deform else {e: ob.datapose.mapping_dict()[e] for e in EFFECTORS}


def misses_mm(bpy, ob, cell: Cell) -> dict:
    """(frame, effector) -> real mm between the deforming bone's evaluated world head and its empty's
    evaluated world position, at every keyframe."""
    bones, props, scene = deforming_bones(ob, cell), ob.datapose, bpy.context.scene
    out = {}
    for k in props.keyframes:
        scene.frame_set(k.frame)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = ob.evaluated_get(dg)
        for e, bone in bones.items():
            head = np.array(ev.matrix_world @ ev.pose.bones[bone].head)
            target = np.array(getattr(props, e).evaluated_get(dg).matrix_world.translation)
            out[k.frame, e] = float(np.linalg.norm(head - target) * mm_per_unit(bpy))
    return out


def unexpected_warnings(reports, cell: Cell) -> list[str]:
    """The warnings reported but the cell's known balance ones (``Cell.off_balance``)."""
    return [m for m in messages(reports, "WARNING")
            if not any(f"keyframe {f}: the centre of mass is" in m for f in cell.off_balance)]


def prepare(bpy, addon, cell: Cell, request, shared_data):
    """Build the cell's rig, then Auto Map -> Import Reference -> Setup Targets (each must finish)."""
    ob = cell.build(bpy, request, shared_data)
    assert bpy.context.view_layer.objects.active == ob
    result, reports = run(bpy.ops.datapose.auto_map, addon)
    assert result == {'FINISHED'}, (result, reports)
    if cell.naming in EXPECTED:
        assert ob.datapose.mapping_dict() == EXPECTED[cell.naming]
    result, reports = run(bpy.ops.datapose.import_reference, addon, filepath=str(shared_data / REFERENCE))
    assert result == {'FINISHED'}, (result, reports)
    assert bpy.context.view_layer.objects.active == ob
    result, reports = run(bpy.ops.datapose.setup_targets, addon)
    assert result == {'FINISHED'}, (result, reports)
    assert [k.frame for k in ob.datapose.keyframes] == list(cell.frames)
    return ob


def timed(bpy, addon, op):
    start = time.perf_counter()
    result, reports = run(op, addon)
    return result, reports, time.perf_counter() - start


def drag_left_hand(bpy, ob, cell: Cell):
    """The left hand's empty dragged 10 cm (real) up at the drag keyframe, not keyed; its new world
    position (Blender units)."""
    scene = bpy.context.scene
    scene.frame_set(cell.drag_frame)
    empty = ob.datapose.left_hand
    empty.location.z += DRAG_M / scene.unit_settings.scale_length  # unparented: location is world
    bpy.context.view_layer.update()
    return np.array(empty.matrix_world.translation)


@pytest.fixture(scope="module", autouse=True)
def _table():
    yield
    if RESULTS:
        print("\nrig matrix (this process): cell | generate max mm | regenerate max mm | generate s | "
              "regenerate s")
        for line in RESULTS:
            print(_line(*line))


def _line(cell, gen_mm, regen_mm, gen_s, regen_s) -> str:
    def mm(v):
        return "   n/a" if v is None else f"{v:9.4f}"

    def s(v):
        return "  n/a" if v is None else f"{v:6.2f}"

    return f"{cell:26s} | {mm(gen_mm)} | {mm(regen_mm)} | {s(gen_s)} | {s(regen_s)}"


# --- the matrix ----------------------------------------------------------------------------------

@pytest.mark.parametrize("cell", _params())
def test_matrix_targets_met_on_the_deforming_bones(bpy, addon, shared_data, request, record_property, cell):
    ob = prepare(bpy, addon, cell, request, shared_data)
    gen_mm = regen_mm = gen_s = regen_s = None
    try:
        result, reports, gen_s = timed(bpy, addon, bpy.ops.datapose.generate)
        assert result == {'FINISHED'}, (result, reports)
        assert ob.animation_data.action.name == f"{ob.name}_DataPose"
        generated = misses_mm(bpy, ob, cell)
        gen_mm = max(generated.values())
        assert gen_mm < TOLERANCE_MM, generated
        assert not unexpected_warnings(reports, cell), reports

        dragged = drag_left_hand(bpy, ob, cell)
        result, reports, regen_s = timed(bpy, addon, bpy.ops.datapose.regenerate)
        assert result == {'FINISHED'}, (result, reports)
        assert any("regenerated 1 moved target" in m for m in messages(reports, "INFO")), reports
        regenerated = misses_mm(bpy, ob, cell)
        regen_mm = max(regenerated.values())
        # the drag is kept (keyed by regenerate), so the hand was measured against the dragged target
        bpy.context.scene.frame_set(cell.drag_frame)
        np.testing.assert_allclose(np.array(ob.datapose.left_hand.matrix_world.translation), dragged,
                                   atol=1e-6 / bpy.context.scene.unit_settings.scale_length)
        assert regen_mm < TOLERANCE_MM, regenerated
        assert not unexpected_warnings(reports, cell), reports
    finally:
        RESULTS.append((cell.id, gen_mm, regen_mm, gen_s, regen_s))
        record_property("generate_max_mm", gen_mm)
        record_property("regenerate_max_mm", regen_mm)
        record_property("generate_s", gen_s)
        record_property("regenerate_s", regen_s)
        print("\n" + _line(*RESULTS[-1]))


def test_plain_rig_ik_handles_are_keyed_where_the_ik_keeps_the_baked_pose(bpy, addon, shared_data, request):
    """On a hand-made IK rig (``rigs.metarig_ik``), the bake keys the IK targets and poles (those the
    pose needs off their rest) so the IK chains take the pose baked on the bones: at every keyframe, after Generate and after a drag and
    Regenerate, each limb bone's evaluated head is within 1 mm of where it is with every constraint
    muted (the FK pose). Before, the IK pulled each hand and foot back to where its target rested (a
    dragged hand ended 99 mm from its empty), and a foot parented to its IK control or a hand under
    the IK master made Auto Map fail ("cannot map roles": the limb did not continue through them).
    The user's action is not changed."""
    cell = next(c for c in CELLS if c.id == "metarig_ik_constraints")
    ob = prepare(bpy, addon, cell, request, shared_data)
    user = ob.animation_data.action
    user_keys = {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
                 for fc in convert.action_fcurves(user)}
    limbs = [f"{b}.{s}" for s in "LR" for b in ("upper_arm", "forearm", "hand", "thigh", "shin", "foot")]

    def worst_ik_against_fk_mm() -> float:
        def heads():
            out = {}
            for f in cell.frames:
                bpy.context.scene.frame_set(f)
                ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
                out.update({(f, b, end): np.array(ev.matrix_world @ getattr(ev.pose.bones[b], end))
                            for b in limbs for end in ("head", "tail")})
            return out

        with_ik = heads()
        constraints = [c for pb in ob.pose.bones for c in pb.constraints]
        for c in constraints:
            c.mute = True
        try:
            fk = heads()
        finally:
            for c in constraints:
                c.mute = False
        return max(float(np.linalg.norm(with_ik[k] - fk[k])) for k in fk) * mm_per_unit(bpy)

    handles = ("hand_ik.L", "hand.R", "foot_ik.L", "foot_ik.R", "knee_pole.L", "knee_pole.R")

    def keyed_or_at_rest() -> set:
        """The handles with a baked location; each other one must rest at every keyframe (the pose
        needs it where it rests: this blocking holds the hands and feet where their targets rest)."""
        baked = {fc.data_path for fc in convert.action_fcurves(ob.animation_data.action)}
        keyed = {h for h in handles if f'pose.bones["{h}"].location' in baked}
        for f in cell.frames:
            bpy.context.scene.frame_set(f)
            for h in set(handles) - keyed:
                assert max(abs(v) for v in ob.pose.bones[h].location) < 1e-6, (h, f)
        return keyed

    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, (result, reports)
    keyed_or_at_rest()
    assert worst_ik_against_fk_mm() < TOLERANCE_MM
    drag_left_hand(bpy, ob, cell)
    result, reports = run(bpy.ops.datapose.regenerate, addon)
    assert result == {'FINISHED'}, (result, reports)
    assert not messages(reports, "WARNING"), reports
    assert max(misses_mm(bpy, ob, cell).values()) < TOLERANCE_MM
    assert "hand_ik.L" in keyed_or_at_rest()  # the dragged hand's IK target moved off its rest
    assert worst_ik_against_fk_mm() < TOLERANCE_MM
    assert {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
            for fc in convert.action_fcurves(user)} == user_keys


def test_root_motion_above_the_root_motion_bone_is_kept(bpy, addon, shared_data, request):
    """On a plain rig whose ``root`` (above the pelvis) carries root motion in the user's action (moving
    and turning at each keyframe, ``rigs.root_motion``), the new action keeps the user's keys on
    ``root`` and the body is posed under it: the targets are met on the deforming bones after Generate
    and after a drag and Regenerate. Before, the bake keyed ``root`` at rest and carried the motion on
    the pelvis (the targets were met, the root motion was gone)."""
    cell = next(c for c in CELLS if c.id == "unreal_root_motion")
    ob = prepare(bpy, addon, cell, request, shared_data)

    def root_keys(action) -> dict:
        return {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
                for fc in convert.action_fcurves(action) if fc.data_path.startswith('pose.bones["root"]')}

    user = root_keys(ob.animation_data.action)
    assert any(len({v for _, v in keys}) > 1 for keys in user.values())  # the root moves
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, (result, reports)
    assert root_keys(ob.animation_data.action) == user
    assert max(misses_mm(bpy, ob, cell).values()) < TOLERANCE_MM
    drag_left_hand(bpy, ob, cell)
    result, reports = run(bpy.ops.datapose.regenerate, addon)
    assert result == {'FINISHED'}, (result, reports)
    assert root_keys(ob.animation_data.action) == user
    assert max(misses_mm(bpy, ob, cell).values()) < TOLERANCE_MM


@pytest.mark.parametrize("variant", ["pelvis_rides", "pelvis_without_inherited_rotation"])
def test_root_motion_with_a_pelvis_that_rides_or_does_not_inherit(bpy, addon, shared_data, request, variant):
    """The root-motion rig (``unreal_root_motion``) with a Child Of to a moving empty on the pelvis itself
    (``rigs.ride``: the constraint acts on the pelvis as its parent ``root`` poses it, so it comes first
    in ``convert.body_matrix``; the other order missed by 867 mm), or with a pelvis that does not
    inherit ``root``'s rotation (``root`` does not carry the body then: it is keyed at rest as before;
    posed under it, the pelvis missed by 243 mm): the targets are met on the deforming bones."""
    def build(bpy, request, shared_data):
        ob = _cmu_root_motion(bpy, request, shared_data)
        if variant == "pelvis_rides":
            rigs.ride(bpy, ob, ["pelvis"])
        else:
            ob.data.bones["pelvis"].use_inherit_rotation = False
        return ob

    base = next(c for c in CELLS if c.id == "unreal_root_motion")
    cell = Cell(f"unreal_root_motion_{variant}", build, base.frames, base.drag_frame, naming=base.naming)
    ob = prepare(bpy, addon, cell, request, shared_data)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, (result, reports)
    assert max(misses_mm(bpy, ob, cell).values()) < TOLERANCE_MM
    baked = {fc.data_path: [k.co[1] for k in fc.keyframe_points] for fc in convert.action_fcurves(
        ob.animation_data.action) if fc.data_path.startswith('pose.bones["root"]') and fc.array_index == 1}
    moving = len(set(np.round(baked['pose.bones["root"].location'], 9))) > 1
    assert moving == (variant == "pelvis_rides"), baked


def test_a_root_tilting_over_time_is_keyed_at_rest_as_before(bpy, addon, shared_data, request):
    """A ``root`` above the pelvis that pitches over the keyframes (about a horizontal axis) would stand
    the body on a slanted ground, so it does not carry the body: it is keyed at rest as before, the
    pelvis carrying the whole motion, and the targets are met (``problem._read_keyframes``)."""
    from mathutils import Quaternion

    cell = next(c for c in CELLS if c.id == "unreal_root")
    ob = prepare(bpy, addon, cell, request, shared_data)
    pb = ob.pose.bones["root"]
    pb.rotation_mode = 'QUATERNION'
    for i, f in enumerate(cell.frames):
        pb.rotation_quaternion = Quaternion((1.0, 0.0, 0.0), 0.2 * i)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, (result, reports)
    assert max(misses_mm(bpy, ob, cell).values()) < TOLERANCE_MM
    keys = {fc.array_index: [k.co[1] for k in fc.keyframe_points] for fc in convert.action_fcurves(
        ob.animation_data.action) if fc.data_path == 'pose.bones["root"].rotation_quaternion'}
    assert keys and all(np.allclose(v, 1.0 if i == 0 else 0.0) for i, v in keys.items()), keys


def test_limit_rotation_and_ik_locks_declare_the_hinges(bpy, metarig):
    """``convert.rig_hinges`` reads a forearm's or shin's own hinge from a Limit Rotation holding two
    local axes at zero (the free axis's range kept, radians) or from an IK's axis locks; a lock that
    leaves only the bone's long axis free (a twist bone's) declares none."""
    import math

    rigs.metarig_hinged(bpy, metarig)
    mapping = {"left_upper_arm": "upper_arm.L", "left_forearm": "forearm.L", "left_hand": "hand.L",
               "right_upper_arm": "upper_arm.R", "right_forearm": "forearm.R", "right_hand": "hand.R",
               "left_thigh": "thigh.L", "left_shin": "shin.L", "left_foot": "foot.L",
               "right_thigh": "thigh.R", "right_shin": "shin.R", "right_foot": "foot.R"}
    hinges = convert.rig_hinges(metarig, mapping)
    assert set(hinges) == {"left_forearm", "right_forearm", "left_shin", "right_shin"}
    assert (hinges["left_forearm"].lower, hinges["left_forearm"].upper) == pytest.approx(
        (math.radians(-10.0), math.radians(150.0)))
    frame = convert.core_frame(metarig)[:3, :3]
    x = frame @ np.array(metarig.data.bones["forearm.L"].matrix_local)[:3, 0]
    np.testing.assert_allclose(hinges["left_forearm"].axis, x / np.linalg.norm(x), atol=1e-6)
    twist = metarig.pose.bones["forearm.R"].constraints[0]
    twist.min_y, twist.max_y, twist.min_x, twist.max_x = -1.0, 1.0, 0.0, 0.0  # only the long axis (Y) free
    shin = metarig.pose.bones["shin.L"]
    shin.constraints.remove(shin.constraints[0])
    ik = shin.constraints.new('IK')
    ik.target, ik.subtarget = metarig, "hand.L"
    shin.lock_ik_y = shin.lock_ik_z = True
    hinges = convert.rig_hinges(metarig, mapping)
    assert "right_forearm" not in hinges
    assert hinges["left_shin"].lower == -np.inf and hinges["left_shin"].upper == np.inf


def test_limit_rotations_on_ball_joints_are_read_as_the_rigs_own_limits(bpy, metarig):
    """``convert.rig_limits`` reads each mapped bone's local-space Limit Rotations as a ``RigLimit`` in the
    constraint's Euler order (*Auto*: the bone's own Euler mode, XYZ for a quaternion bone), ranges of two
    constraints intersected, *Legacy Behavior* read without wrapping (alike within ±180°, so one box with
    a wrapping one there); not a muted one, one in another
    space, one on a bone that does not inherit its parent's rotation, one in an IK chain, nor one another
    constraint after it may turn past. Its Euler angles are Blender's (``core.rotations.euler_angles``
    against ``mathutils``, every order, angles up to ±180°: of the two sets of angles of a rotation,
    Blender reads the one whose absolute angles sum the less)."""
    import math

    from mathutils import Euler, Matrix

    from datapose.core.rotations import euler_angles

    rigs.metarig_limited(bpy, metarig)
    mapping = {"left_upper_arm": "upper_arm.L", "right_upper_arm": "upper_arm.R", "right_thigh": "thigh.R",
               "chest": "spine.003", "left_forearm": "forearm.L", "left_hand": "hand.L", "neck": "spine.004",
               "left_thigh": "thigh.L", "left_shin": "shin.L"}
    bones = metarig.pose.bones
    second = bones["upper_arm.L"].constraints.new('LIMIT_ROTATION')
    second.owner_space, second.use_limit_x, second.min_x, second.max_x = 'LOCAL', True, 0.1, 1.0
    for name, space, mute in (("forearm.L", 'LOCAL', True), ("hand.L", 'WORLD', False), ("spine.004", 'LOCAL', False),
                              ("thigh.L", 'LOCAL', False), ("shin.L", 'LOCAL', False)):
        c = bones[name].constraints.new('LIMIT_ROTATION')
        c.owner_space, c.mute, c.use_limit_y, c.max_y = space, mute, True, 0.5
    metarig.data.bones["spine.004"].use_inherit_rotation = False
    bones["spine.003"].constraints[0].use_legacy_behavior = True
    ik = bones["shin.L"].constraints.new('IK')  # shin.L and thigh.L in its chain
    ik.target, ik.chain_count = metarig, 2
    ik.subtarget = "hand.R"
    legacy = bones["upper_arm.R"].constraints.new('LIMIT_ROTATION')  # within ±180°: one box with the other
    legacy.owner_space, legacy.use_legacy_behavior, legacy.use_limit_x, legacy.min_x, legacy.max_x = 'LOCAL', True, True, -0.2, 0.2
    copy = bones["thigh.R"].constraints.new('COPY_ROTATION')  # after the limit: it may turn past it
    copy.target, copy.subtarget, copy.influence = metarig, "thigh.L", 0.5
    limits = convert.rig_limits(metarig, mapping, convert.skeleton_from_armature(metarig))
    assert set(limits) == {"left_upper_arm", "right_upper_arm", "chest"}
    assert [limits[r].order for r in ("left_upper_arm", "right_upper_arm")] == ["XYZ", "ZXY"]
    assert limits["left_upper_arm"].lower == pytest.approx((0.1, math.radians(-30), math.radians(-30)))
    assert limits["left_upper_arm"].upper == pytest.approx((math.radians(30), math.radians(30), math.radians(30)))
    assert limits["left_upper_arm"].wrap and not limits["chest"].wrap
    assert limits["right_upper_arm"].lower[0] == pytest.approx(-0.2) and limits["right_upper_arm"].wrap
    rng = np.random.default_rng(0)
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        matrices = np.array([np.array(Euler(a, order).to_matrix()) for a in rng.uniform(-np.pi, np.pi, (200, 3))])
        blender = np.array([np.array(Matrix(m.tolist()).to_euler(order)) for m in matrices])
        assert (np.abs(blender[:, "XYZ".index(order[1])]) > np.pi / 2).any()  # its middle angle beyond ±90°
        np.testing.assert_allclose(np.angle(np.exp(1j * (euler_angles(matrices, order) - blender))), 0.0, atol=1e-5)


def _rolled_controls(shoulder: bool):
    """The copy-controls rig with ``c_upper_arm.L`` rolled 40° from its bone (the two rest apart); with
    ``shoulder``, ``c_shoulder.L`` (its parent, which ``shoulder.L`` follows) rolled 25° and turned too."""
    def build(bpy, request, shared_data):
        import math

        ob = rigs.metarig_copy_controls(bpy, request.getfixturevalue("metarig"))

        def roll(eb):
            eb["c_upper_arm.L"].roll += math.radians(40)
            if shoulder:
                eb["c_shoulder.L"].roll += math.radians(25)
        rigs._edit(bpy, ob, roll)
        if shoulder:
            pb = ob.pose.bones["c_shoulder.L"]
            pb.rotation_mode = 'XYZ'
            pb.rotation_euler = (0.2, -0.3, 0.25)
            bpy.context.view_layer.update()
        return ob
    return build


@pytest.mark.parametrize("build, control", [(_rigify(False), "upper_arm_fk.L"), (_rigify(False), "hand_fk.L"),
                                            (_metarig_copy_controls(False), "c_forearm.L"),
                                            (_metarig_copy_controls(False, follow="rotation"), "c_upper_arm.L"),
                                            (_metarig_copy_controls(False, follow="local"), "c_upper_arm.L"),
                                            (_metarig_copy_controls(True, follow="armature"), "c_thigh.R"),
                                            (_rolled_controls(False), "c_upper_arm.L"),
                                            (_rolled_controls(True), "c_upper_arm.L")],
                         ids=["rigify_upper_arm", "rigify_hand", "copy_controls_forearm", "copy_rotation_upper_arm",
                              "local_copy_upper_arm", "armature_bound_flat_thigh", "rolled_control_upper_arm",
                              "rolled_control_and_parent_upper_arm"])
def test_a_controls_limit_rotation_limits_the_bone_that_follows_it(bpy, addon, shared_data, request, build, control):
    """A Limit Rotation (local space) on the control a model bone follows (Rigify's FK control of an
    ``ORG-`` bone, through its ``MCH-`` parents; a control skeleton's twin, copied in world or local
    space, bound by an Armature constraint to a flattened skeleton's bone, or rolled apart from its
    bone) is read as that joint's ``RigLimit``, with the fixed turn from the joint's
    pose rotation to the control's (``offset``): at random poses of the control, the limit's Euler
    angles of the model bone's pose rotation (from the evaluated rig) are the control's own, as
    Blender's constraint reads and clamps them. Before, only the model bone's own limits were read,
    and a Rigify rig limited on its FK controls baked 0.66-0.86 mm off in 5.8-7.3 s (by aiming), N2's
    drag 100.6 mm off; a local-space or Armature-bound control's limit was not read either (P: 82.6 mm
    after a drag across the body)."""
    import math

    from mathutils import Euler, Matrix

    ob = build(bpy, request, shared_data)
    c = ob.pose.bones[control].constraints.new('LIMIT_ROTATION')
    c.owner_space, c.euler_order = 'LOCAL', 'ZXY'
    for a, r in zip("xyz", (0.4, 0.3, 0.5), strict=True):
        setattr(c, f"use_limit_{a}", True)
        setattr(c, f"min_{a}", -r)
        setattr(c, f"max_{a}", r)
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    mapping = ob.datapose.mapping_dict()
    model_bone = next(m for m in mapping.values() if m and followed_bone(ob, ob.pose.bones[m]) == control)
    role = next(r for r, m in mapping.items() if m == model_bone)
    limit = convert.rig_limits(ob, mapping, convert.skeleton_from_armature(ob))[role]
    assert limit.order == 'ZXY' and limit.upper == pytest.approx((0.4, 0.3, 0.5))
    rolled = "rolled" in request.node.callspec.id
    assert (limit.offset is not None) == rolled

    skeleton = convert.skeleton_from_armature(ob)
    parent_of = {model_bone: skeleton.names[skeleton.parents[skeleton.index(model_bone)]],
                 control: ob.data.bones[control].parent.name}

    def local(name):  # the evaluated pose rotation of a bone relative to its (core) parent's, from its rest
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).pose.bones
        rest, parent = ob.data.bones, parent_of[name]
        rel = np.array(rest[parent].matrix_local.inverted() @ rest[name].matrix_local)[:3, :3]
        pose = np.array(ev[parent].matrix.inverted() @ ev[name].matrix)[:3, :3]
        return convert._rotation_part(rel.T @ pose)

    rng, clamped = np.random.default_rng(0), 0
    pb = ob.pose.bones[control]
    pb.rotation_mode = 'QUATERNION'
    for angles in rng.uniform(-0.8, 0.8, (8, 3)):
        pb.rotation_quaternion = Euler(angles, 'XYZ').to_quaternion()
        bpy.context.view_layer.update()
        own = np.array(Matrix(local(control).tolist()).to_euler('ZXY'))
        np.testing.assert_allclose(limit.angles(local(model_bone)[None])[0], own, atol=2e-5)
        assert (np.abs(own) <= np.array([0.4, 0.3, 0.5]) + 1e-5).all()  # Blender clamped the control
        clamped += bool((np.abs(angles) > np.array([0.4, 0.3, 0.5])).any())
    assert clamped and math.isfinite(limit.lower[0])


def test_the_limits_read_are_the_same_at_every_frame_and_kept_while_they_read_alike(bpy, addon, shared_data, request):
    """What ``convert.rig_limits`` reads does not depend on the current frame: a Limit Rotation whose
    influence is keyed 0 -> 1 is read at the frame where it is 0, and a limit on Rigify's FK upper arm
    is not read at any frame once ``FK_limb_follow`` is keyed (it drives the Copy Rotation that turns
    the control's parent away from the shoulder's at some frames only). The cached body model
    (``problem.cached_model``) is kept over a frame change and a keyed IK/FK switch (the bake keys
    them), and rebuilt when the reading changes: that keyed follow, or the control's parent turned.
    Before, each limit was read as it stood at the current frame (P: the first unread at frame 1,
    41.9-62.0 mm off; the second read at one frame and not the other, so the model was rebuilt on a
    frame change), and the cache key missed a turned parent (R11: a stale limit kept)."""
    ob = _rigify(False)(bpy, request, shared_data)
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    mapping, skeleton = ob.datapose.mapping_dict(), convert.skeleton_from_armature(ob)
    arm, leg = (ob.pose.bones[b].constraints.new('LIMIT_ROTATION') for b in ("upper_arm_fk.L", "thigh_fk.R"))
    for c in (arm, leg):
        c.owner_space, c.use_limit_x, c.min_x, c.max_x = 'LOCAL', True, -0.3, 0.3
    for f, v in ((1, 0.0), (15, 1.0)):
        leg.influence = v
        leg.keyframe_insert("influence", frame=f)

    def read_at(frame):
        bpy.context.scene.frame_set(frame)
        return convert.rig_limits(ob, mapping, skeleton), problem.cached_model(ob)[1]

    (first, model), (again, same) = read_at(1), read_at(15)
    assert first == again and set(first) == {"left_upper_arm", "right_thigh"} and same is model
    for bone in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
        ob.pose.bones[bone].keyframe_insert('["IK_FK"]', frame=1)
    assert read_at(15)[1] is model
    follow = ob.pose.bones["upper_arm_parent.L"]
    for f, v in ((1, 0.0), (15, 1.0)):
        follow["FK_limb_follow"] = v
        follow.keyframe_insert('["FK_limb_follow"]', frame=f)
    (first, followed), (again, same) = read_at(1), read_at(15)
    assert first == again and set(first) == {"right_thigh"} and same is followed is not model
    assert set(followed.limits) == {"right_thigh"}
    parent = ob.pose.bones["MCH-thigh_parent.R"]
    parent.rotation_mode = 'XYZ'
    parent.rotation_euler.x = 0.3  # the thigh's control no longer turns with the pelvis alone
    bpy.context.view_layer.update()
    assert "right_thigh" not in read_at(15)[1].limits


def test_a_constraint_driven_by_the_frame_or_a_keyed_channel_acts(bpy, metarig):
    """``convert.constraint_acts``: a constraint at influence 0 now acts (at some frame) when its
    influence is keyed to change, driven by an expression of the frame, or driven by a keyed channel
    that changes, an array element included (``rotation_euler[0]``); not when driven by an unkeyed
    property, nor keyed at one value (P2: a whole-character keying of Rigify's ``FK_limb_follow`` left
    its arm's limit unread). Before (R11), the frame and the element were taken as constant."""
    bones = metarig.pose.bones
    made = {}
    for name in ("frame", "element", "still", "keyed", "held", "sampled"):
        c = bones["upper_arm.L"].constraints.new('LIMIT_ROTATION')
        c.name, c.influence = name, 0.0
        made[name] = c
    for f in (1, 10):
        made["held"].keyframe_insert("influence", frame=f)
    for name in ("keyed", "sampled"):
        made[name].keyframe_insert("influence", frame=10)
        made[name].influence = 0.5
        made[name].keyframe_insert("influence", frame=1)
        made[name].influence = 0.0
    sampled = next(fc for fc in convert.object_fcurves(metarig) if '"sampled"' in fc.data_path)
    sampled.convert_to_samples(1, 10)  # no keys left, only samples (R12: taken for one value)
    bones["hand.R"]["knob"] = 0.0
    bones["forearm.R"].rotation_mode = 'XYZ'
    bones["forearm.R"].keyframe_insert("rotation_euler", index=0, frame=1)
    bones["forearm.R"].rotation_euler.x = 0.4
    bones["forearm.R"].keyframe_insert("rotation_euler", index=0, frame=10)
    for name, kind, path, expression in (("frame", None, None, "frame > 10"),
                                         ("element", 'SINGLE_PROP', 'pose.bones["forearm.R"].rotation_euler[0]', "v"),
                                         ("still", 'SINGLE_PROP', 'pose.bones["hand.R"]["knob"]', "v")):
        d = made[name].driver_add("influence").driver
        d.type, d.expression = 'SCRIPTED', expression
        if kind:
            v = d.variables.new()
            v.name, v.type = "v", kind
            v.targets[0].id, v.targets[0].data_path = metarig, path
    bpy.context.view_layer.update()
    acts = convert.constraint_acts(metarig)
    assert {n: acts("upper_arm.L", c) for n, c in made.items()} == {"frame": True, "element": True, "still": False,
                                                                    "keyed": True, "held": False, "sampled": True}
    metarig.animation_data.action_blend_type = 'ADD'  # the held keys add to what plays under them
    assert convert.constraint_acts(metarig)("upper_arm.L", made["held"])


def test_a_rigify_controls_limit_is_read_past_the_switched_copies_only(bpy, addon, shared_data, request):
    """On a Rigify rig the FK control's limit is read although its ORG bone then copies the IK chain at
    an influence the IK/FK switch drives (the bake sets it to FK), and although ``FK_limb_follow`` is
    keyed, at one value, at every keyframe (a whole-character keying); not once the ORG bone also
    copies another bone's rotation at half influence (P2: read, and the aimed bakes crashed on a
    singular matrix), or fully at FK by a driver of the switch (R12: read), nor with
    ``FK_limb_follow`` keyed 0 -> 1."""
    ob = _rigify(False)(bpy, request, shared_data)
    rigs.add_limit(ob.pose.bones["upper_arm_fk.L"], 'XYZ', ((-30, 30),) * 3)
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    mapping, skeleton = ob.datapose.mapping_dict(), convert.skeleton_from_armature(ob)

    def read():
        return "left_upper_arm" in convert.rig_limits(ob, mapping, skeleton)

    assert read()
    follow = ob.pose.bones["upper_arm_parent.L"]
    for f in (1, 15, 30):
        follow["FK_limb_follow"] = 0.0
        follow.keyframe_insert('["FK_limb_follow"]', frame=f)
    assert read()
    follow["FK_limb_follow"] = 1.0
    follow.keyframe_insert('["FK_limb_follow"]', frame=15)
    assert not read()
    for f in (1, 15, 30):
        follow["FK_limb_follow"] = 0.0
        follow.keyframe_insert('["FK_limb_follow"]', frame=f)
    assert read()
    extra = ob.pose.bones["ORG-upper_arm.L"].constraints.new('COPY_ROTATION')
    extra.target, extra.subtarget = ob, "torso"
    driven = extra.driver_add("influence").driver  # the switch drives it, but it acts fully at FK
    driven.type, driven.expression = 'SCRIPTED', "var"
    var = driven.variables.new()
    var.name, var.targets[0].id, var.targets[0].data_path = "var", ob, 'pose.bones["upper_arm_parent.L"]["IK_FK"]'
    assert not read()
    extra.driver_remove("influence")
    extra.influence = 0.5
    assert not read()


def test_a_warning_of_the_rig_moving_a_bone_names_the_limits_left_unread(bpy, addon, metarig, shared_data):
    """Where the rig keeps a hand off a target the pose reaches, the warning names the Limit Rotations the
    body model did not read (``convert.unread_limits``): here the left arm's, locked at rest but each
    followed by a Copy Scale (which may turn the bone, so the limit is not the last word). Before, it
    named only the constraints on the deforming bone and its parents (P2: the unread FK control's
    limit of a Rigify rig went unnamed)."""
    rigs.metarig_blocking(bpy, metarig)
    for bone in ("upper_arm.L", "forearm.L"):
        pb = metarig.pose.bones[bone]
        rigs.add_limit(pb, 'XYZ', ((0, 0),) * 3)
        scale = pb.constraints.new('COPY_SCALE')
        scale.target, scale.subtarget = metarig, "spine"
    for op in (bpy.ops.datapose.auto_map, bpy.ops.datapose.setup_targets):
        assert run(op, addon)[0] == {'FINISHED'}
    metarig.datapose.use_mu = False
    model = problem.cached_model(metarig)[1]
    assert "left_upper_arm" not in model.limits
    mapping = metarig.datapose.mapping_dict()
    assert convert.unread_limits(metarig, mapping, model, "left_hand") == ["upper_arm.L", "forearm.L"]
    assert convert.unread_limits(metarig, mapping, model, "right_hand") == []  # they do not carry it
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    moved = [m for m in messages(reports, "WARNING") if "the rig moves it" in m]
    assert moved and all("not read into the body model: the Limit Rotations on upper_arm.L, forearm.L" in m
                         for m in moved), reports


def test_a_joints_limits_turn_it_in_blenders_order(bpy, addon, shared_data, request):
    """A joint limited on its control and on its own bone (Rigify's FK upper arm in ZXY, then its ORG bone
    in XYZ: ``rigs.rigify_limited``) reads both, the control's first: ``RigLimit.clamp`` turns a pose
    beyond them as Blender does (the control clamped, the bone copying it, then clamped), at random
    poses of the control. Before, the bone's own came first (R11: 0.3-8.7° off Blender's)."""
    from mathutils import Euler

    ob = rigs.rigify_limited(bpy, _rigify(False)(bpy, request, shared_data))
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    mapping = ob.datapose.mapping_dict()
    limit = convert.rig_limits(ob, mapping, convert.skeleton_from_armature(ob))["right_upper_arm"]
    assert (limit.order, [b.order for b in limit.also]) == ('ZXY', ['XYZ']) and limit.offset is None
    rest, pb = ob.data.bones, ob.pose.bones["upper_arm_fk.R"]
    pb.rotation_mode = 'QUATERNION'
    for angles in np.random.default_rng(1).uniform(-1.0, 1.0, (8, 3)):
        turn = Euler(angles, 'XYZ')
        pb.rotation_quaternion = turn.to_quaternion()
        bpy.context.view_layer.update()
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).pose.bones
        org = rest["ORG-upper_arm.R"]
        rel = np.array(org.parent.matrix_local.inverted() @ org.matrix_local)[:3, :3]
        got = convert._rotation_part(rel.T @ np.array(ev[org.parent.name].matrix.inverted() @ ev[org.name].matrix)[:3, :3])
        np.testing.assert_allclose(limit.clamp(np.array(turn.to_matrix())[None])[0], got, atol=2e-5)


def test_a_controls_limit_is_left_where_the_bone_does_not_take_the_controls_turn(bpy, addon, request, shared_data):
    """A control's limit is not read where the bone following it ends elsewhere: in an IK chain, or
    with a Damped Track at full influence after the follow; an Armature constraint without targets
    before the follow changes nothing (R11: ``rig_limits`` raised IndexError on it, on any such rig, and read
    the limit of a bone an IK turns)."""
    ob = _metarig_copy_controls(False)(bpy, request, shared_data)
    c = ob.pose.bones["c_upper_arm.L"].constraints.new('LIMIT_ROTATION')
    c.owner_space, c.use_limit_x, c.min_x, c.max_x = 'LOCAL', True, -0.1, 0.1
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    mapping = ob.datapose.mapping_dict()

    def read():
        return set(convert.rig_limits(ob, mapping, convert.skeleton_from_armature(ob)))

    bones = ob.pose.bones
    empty = bones["upper_arm.L"].constraints
    empty.new('ARMATURE')  # no targets, before the follow
    empty.move(len(empty) - 1, 0)
    assert read() == {"left_upper_arm"}
    track = bones["upper_arm.L"].constraints.new('DAMPED_TRACK')
    track.target = ob
    track.subtarget = "spine.006"
    assert read() == set()
    bones["upper_arm.L"].constraints.remove(track)
    ik = bones["forearm.L"].constraints.new('IK')
    ik.target, ik.subtarget, ik.chain_count = ob, "c_hand.L", 2
    assert read() == set()


@pytest.mark.parametrize("cell", [c for c in CELLS if c.id in ("metarig", "rigify_fk", "metarig_ik_constraints",
                                                                  "metarig_copy_controls", "mixamo_cm_obj_scaled")], ids=lambda c: c.id)
def test_restore_puts_the_rig_back_as_it_was(bpy, addon, shared_data, request, cell):
    """Generate, then Restore Original Action: every bone is where it was before Generate at every
    keyframe (1e-6 of the rig's size), the bones and IK/FK switches the user's action does not key
    included. Before, those kept the last baked pose (the metarig's unkeyed arms and pelvis moved its
    bones up to 0.59 m, a Rigify rig's up to 0.79 m)."""
    ob = prepare(bpy, addon, cell, request, shared_data)
    user = ob.animation_data.action

    def heads():
        out = []
        for f in cell.frames:
            bpy.context.scene.frame_set(f)
            ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
            out.append([np.array(ev.matrix_world @ pb.head) for pb in ev.pose.bones])
        return np.array(out)

    before = heads()
    assert run(bpy.ops.datapose.generate, addon)[0] == {'FINISHED'}
    assert np.abs(heads() - before).max() > 1e-3 * np.ptp(before)  # the bake moved the rig
    assert run(bpy.ops.datapose.restore_action, addon)[0] == {'FINISHED'}
    assert ob.animation_data.action == user
    np.testing.assert_allclose(heads(), before, atol=1e-6 * np.ptp(before))


# --- the user's finger animation is kept ---------------------------------------------------------

@pytest.mark.parametrize("cell", _params())
def test_matrix_keeps_the_users_finger_animation(bpy, addon, shared_data, request, cell):
    """A finger bone keyed at two keyframes of the user's action keeps that rotation after Generate and
    after Regenerate (compared as the evaluated basis rotation, 1e-5)."""
    ob = cell.build(bpy, request, shared_data)
    finger = rigs.FINGER[cell.naming]
    keyed = rigs.key_finger(bpy, ob, finger, {cell.frames[0]: 0.3, cell.frames[1]: 0.6})
    assert bpy.context.view_layer.objects.active == ob
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    assert run(bpy.ops.datapose.import_reference, addon, filepath=str(shared_data / REFERENCE))[0] == {'FINISHED'}
    assert run(bpy.ops.datapose.setup_targets, addon)[0] == {'FINISHED'}
    assert [k.frame for k in ob.datapose.keyframes] == list(cell.frames)

    def finger_rotations():
        out = {}
        for f in keyed:
            bpy.context.scene.frame_set(f)
            ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
            out[f] = np.array(ev.pose.bones[finger].matrix_basis.to_3x3())
        return out

    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, (result, reports)
    for f, got in finger_rotations().items():
        np.testing.assert_allclose(got, np.array(keyed[f]), atol=1e-5, err_msg=f"{finger} after generate, {f}")
    drag_left_hand(bpy, ob, cell)
    result, reports = run(bpy.ops.datapose.regenerate, addon)
    assert result == {'FINISHED'}, (result, reports)
    for f, got in finger_rotations().items():
        np.testing.assert_allclose(got, np.array(keyed[f]), atol=1e-5, err_msg=f"{finger} after regenerate, {f}")


# --- the rig builders ----------------------------------------------------------------------------

def test_cmu_rig_variants_are_posed_alike_in_the_world(bpy, shared_data):
    """Every CMU-made variant (units, object transform, root bone, A-pose rest, names) has its bones where
    the metre Mixamo rig has them, at every keyframe: the cells differ only in how the rig is built."""
    def world_heads(naming, variant):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        ob = rigs.cmu_rig(bpy, shared_data, naming, variant)
        cmu = {v: k for k, v in (rigs.MIXAMO if naming == "mixamo" else rigs.UNREAL).items()}
        metres = bpy.context.scene.unit_settings.scale_length
        out = {}
        for f in rigs.CMU_FRAMES:
            bpy.context.scene.frame_set(f)
            ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
            for pb in ev.pose.bones:
                if pb.name in cmu:
                    out[f, cmu[pb.name], "head"] = np.array(ev.matrix_world @ pb.head) * metres
                    out[f, cmu[pb.name], "tail"] = np.array(ev.matrix_world @ pb.tail) * metres
        return out

    base = world_heads("mixamo", "m")
    assert len(base) == len(rigs.CMU_FRAMES) * 2 * (31 - len(rigs.CMU_EXTRA))
    for naming, variant in (("mixamo", "cm"), ("mixamo", "fbx"), ("mixamo", "cm_scene"), ("unreal", "m"),
                            ("unreal", "root"), ("unreal", "apose")):
        other = world_heads(naming, variant)
        assert other.keys() == base.keys()
        worst = max(float(np.linalg.norm(other[k] - base[k])) for k in base) * 1000
        print(f"{naming}_{variant}: bones at most {worst:.4f} mm from mixamo_m's")
        assert worst < 0.05, (naming, variant, worst)


def test_an_armature_tilting_over_time_is_refused_with_the_frame(bpy, addon, metarig, shared_data, request):
    """The metarig carried by a parent that also tilts 10° at one keyframe: Generate refuses, naming the
    frame and the tilt (balance is judged on one vertical), and bakes nothing."""
    import math

    cell = next(c for c in CELLS if c.id == "metarig_parent_animated")
    ob = prepare(bpy, addon, cell, request, shared_data)
    mover = ob.parent
    mover.rotation_euler = (math.radians(10.0), 0.0, math.radians(30.0))
    mover.keyframe_insert("rotation_euler", frame=15)
    bpy.context.scene.frame_set(1)
    actions = set(bpy.data.actions)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert isinstance(result, RuntimeError), (result, reports)  # an ERROR report raises in background mode
    assert any("at frame 15" in m and "tilts over time" in m and "10.00 degrees" in m
               for m in messages(reports, "ERROR")), reports
    assert set(bpy.data.actions) == actions


def test_a_carrier_tilting_over_time_is_refused_with_the_frame(bpy, addon, metarig, shared_data, request):
    """The metarig riding a vehicle that also pitches 10° at one keyframe: Generate refuses, naming
    the frame, the tilt and the Child Of, and bakes nothing."""
    import math

    cell = next(c for c in CELLS if c.id == "metarig_carried_child_of")
    prepare(bpy, addon, cell, request, shared_data)
    vehicle = bpy.data.objects["vehicle"]
    vehicle.rotation_euler = (math.radians(10.0), 0.0, math.radians(30.0))
    vehicle.keyframe_insert("rotation_euler", frame=15)
    bpy.context.scene.frame_set(1)
    actions = set(bpy.data.actions)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert isinstance(result, RuntimeError), (result, reports)
    assert any("at frame 15" in m and "Child Of" in m and "tilts over time" in m and "10.00 degrees" in m
               for m in messages(reports, "ERROR")), reports
    assert set(bpy.data.actions) == actions


def test_the_warning_names_what_moves_a_bone(bpy, metarig):
    """``controls.constraint_cause`` (the bake's warning when the rig keeps a hand off the solved pose)
    names the constraints (with the bone each takes from, and a hint to map those) and the drivers on
    the bone and its ancestors."""
    assert controls.constraint_cause(metarig, "hand.L") == "no constraints or drivers: the bone's own animation"
    metarig.pose.bones["forearm.L"].driver_add("rotation_quaternion", 1).driver.expression = "0.6"
    c = metarig.pose.bones["upper_arm.L"].constraints.new('COPY_ROTATION')
    c.target, c.subtarget = metarig, "spine"
    cause = controls.constraint_cause(metarig, "hand.L")
    assert "a driver on forearm.L rotation_quaternion[1]" in cause and "Copy Rotation on upper_arm.L from spine" in cause
    assert cause.endswith("if the rig is posed from spine, map those bones in the roles"), cause
    assert "forearm.R" not in controls.constraint_cause(metarig, "hand.R")
    # a bone copying another armature's (an export rig following a control rig) names that armature and bone
    controls_rig = bpy.data.objects.new("controls", bpy.data.armatures.new("controls"))
    c = metarig.pose.bones["hand.R"].constraints.new('COPY_TRANSFORMS')
    c.target, c.subtarget = controls_rig, "hand_ctrl.R"
    assert "Copy Transforms on hand.R from hand_ctrl.R of controls" in controls.constraint_cause(metarig, "hand.R")


def test_the_body_model_is_rebuilt_when_what_shapes_its_skeleton_changes(bpy, metarig):
    """The cached body model's key (``problem._character_key``) changes with a bone's parent, a Copy
    Transforms making a bone follow another (``armature.followed_bone``) and an IK's target: each can
    change the skeleton the model is built on."""
    from datapose.blender_addon import problem

    keys = [problem._character_key(metarig)]
    c = metarig.pose.bones["hand.L"].constraints.new('COPY_TRANSFORMS')
    c.target, c.subtarget = metarig, "spine"
    keys.append(problem._character_key(metarig))
    ik = metarig.pose.bones["forearm.L"].constraints.new('IK')
    ik.target, ik.subtarget = metarig, "spine"
    keys.append(problem._character_key(metarig))
    ik.subtarget = "spine.001"
    keys.append(problem._character_key(metarig))
    bpy.ops.object.mode_set(mode='EDIT')
    metarig.data.edit_bones["hand.R"].use_connect = False
    metarig.data.edit_bones["hand.R"].parent = metarig.data.edit_bones["spine.003"]
    bpy.ops.object.mode_set(mode='OBJECT')
    keys.append(problem._character_key(metarig))
    assert len(set(keys)) == len(keys)
    assert problem._character_key(metarig) == keys[-1]  # and is stable


def test_a_static_bone_or_curve_parent_is_not_read_frame_by_frame(bpy, metarig):
    """A bone of a still armature, or a curve whose Path Animation is not animated (a new curve has it on),
    does not move the rig: read once, as before (a reviewer's finding); animated, it does (the cells above)."""
    from datapose.blender_addon import convert

    curve = bpy.data.curves.new("c", 'CURVE')
    path = bpy.data.objects.new("path", curve)
    bpy.context.scene.collection.objects.link(path)
    curve.use_path = True  # as a curve added from the Add menu has it
    metarig.parent = path
    assert not convert._placed_by_time(metarig)
    curve.eval_time = 5.0
    curve.keyframe_insert("eval_time", frame=1)
    assert convert._placed_by_time(metarig)
    car = bpy.data.objects.new("car", bpy.data.armatures.new("car"))
    bpy.context.scene.collection.objects.link(car)
    rigs._edit(bpy, car, lambda bones: setattr(bones.new("seat"), "tail", (0.0, 0.0, 0.5)))
    metarig.parent, metarig.parent_type, metarig.parent_bone = car, 'BONE', "seat"
    assert not convert._placed_by_time(metarig)
    car.pose.bones["seat"].keyframe_insert("location", frame=1)
    assert convert._placed_by_time(metarig)


def test_aims_past_an_unread_constraint_hold_through_a_drag_and_beside_an_unreachable_target(
        bpy, addon, shared_data, request):
    """The metarig with a Damped Track at half influence on its right upper arm (a constraint the body
    model does not read; ``_follow_the_rig`` aims the right hand past its targets). A review's findings:
    a live preview while the left hand is dragged baked every keyframe unaimed (the right hand 304-368 mm
    off until the regenerate); and a keyframe with a target no body can reach was never aimed (judged by
    that target's miss, 559 mm off). Now the preview keeps the other keyframes' aims and a keyframe is
    judged by the misses the rig makes on its reachable targets."""
    from datapose.blender_addon import solver

    cell = next(c for c in CELLS if c.id == "metarig_damped_track_half")
    ob = prepare(bpy, addon, cell, request, shared_data)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    assert max(misses_mm(bpy, ob, cell).values()) < TOLERANCE_MM
    assert solver.CACHE[ob.name].aims  # the right hand was aimed
    scene = bpy.context.scene
    scene.frame_set(cell.drag_frame)
    ob.datapose.left_hand.location.z += 0.01
    bpy.context.view_layer.update()
    assert solver.preview(bpy.context, ob) is not None
    frames = [k.frame for k in ob.datapose.keyframes]
    during = misses_mm(bpy, ob, cell)
    assert max(mm for (f, e), mm in during.items() if e == "right_hand" and f != cell.drag_frame) < TOLERANCE_MM, during
    # the aimed hand itself dragged: its aim moves with it (it was drawn 200 mm off during a 1 cm drag)
    scene.frame_set(cell.drag_frame)
    ob.datapose.right_hand.location.z += 0.01
    bpy.context.view_layer.update()
    assert solver.preview(bpy.context, ob) is not None
    assert misses_mm(bpy, ob, cell)[cell.drag_frame, "right_hand"] < 30.0
    # the left hand's target 1.5 m off at the drag keyframe: out of reach there, the right hand still aimed
    scene.frame_set(cell.drag_frame)
    ob.datapose.left_hand.location.x += 1.5 / scene.unit_settings.scale_length
    bpy.context.view_layer.update()
    result, reports = run(bpy.ops.datapose.regenerate, addon)
    assert result == {'FINISHED'}, reports
    k = next(k for k in ob.datapose.keyframes if k.frame == cell.drag_frame)
    assert "left_hand" in k.out_of_reach, (k.out_of_reach, reports)
    after = misses_mm(bpy, ob, cell)
    assert max(after[f, "right_hand"] for f in frames) < TOLERANCE_MM, after


def test_an_aim_never_costs_another_target(bpy, addon, shared_data, request, metarig):
    """A Damped Track on the left upper arm towards the rig's own head (it moves with every pose): aims
    for the left hand went beyond the body's reach, and the polish gave the right hand up (12.7 mm off,
    blamed on its own animation; a grader's finding). Aims the body cannot reach are not baked: the
    right hand is met at every keyframe, the left hand's miss is warned naming the constraint."""
    rigs.metarig_unread_constraint(bpy, metarig, "head")
    cell = next(c for c in CELLS if c.id == "metarig")
    for op, kw in ((bpy.ops.datapose.auto_map, {}), (bpy.ops.datapose.import_reference,
                                                     {"filepath": str(shared_data / REFERENCE)}),
                   (bpy.ops.datapose.setup_targets, {})):
        result, reports = run(op, addon, **kw)
        assert result == {'FINISHED'}, reports
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    got = misses_mm(bpy, metarig, cell)
    assert max(mm for (f, e), mm in got.items() if e != "left_hand") < TOLERANCE_MM, got
    warned = [m for m in messages(reports, "WARNING") if "(left_hand)" in m]
    assert warned and all("Damped Track on upper_arm.L" in m for m in warned), reports
    assert not [m for m in messages(reports, "WARNING") if "(right_hand)" in m], reports


def test_a_hand_the_rig_holds_is_warned_with_how_far_it_was_aimed_and_how_little_it_moved(
        bpy, addon, shared_data, request, metarig):
    """An IK on the left forearm to an empty of the user's (not a target) holds the hand: aiming it past
    the target moves it only as far as the trunk carries the IK's chain. The warning names the IK and says
    how far the hand was aimed past its target and how far that moved the bone (it said only "aimed past
    the target over up to 12 bakes", as if aiming might have helped: a helper's sweep)."""
    import re

    rigs.metarig_unread_constraint(bpy, metarig, "ik_goal")
    for op, kw in ((bpy.ops.datapose.auto_map, {}), (bpy.ops.datapose.import_reference,
                                                     {"filepath": str(shared_data / REFERENCE)}),
                   (bpy.ops.datapose.setup_targets, {}), (bpy.ops.datapose.generate, {})):
        result, reports = run(op, addon, **kw)
        assert result == {'FINISHED'}, reports
    warned = [m for m in messages(reports, "WARNING") if "(left_hand)" in m]
    assert warned and all("Inverse Kinematics on forearm.L" in m for m in warned), reports
    said = [re.search(r"aimed up to ([\d.]+) mm past the target over \d+ bakes?, which moved the bone ([\d.]+) mm", m)
            for m in warned]
    assert all(said), warned
    # where the IK holds the hand, the aims barely move it (keyframe 15: aimed 13 mm past, moved 0.0 mm);
    # elsewhere the trunk the aims move carries the IK's chain (keyframe 1: 495 mm past, moved 38 mm)
    assert any(float(m[2]) < 0.1 * float(m[1]) for m in said), warned


def test_a_keyframe_s_aiming_gain_keeps_what_it_learnt_when_its_effectors_change(addon):
    """The aims' secant gain is one 3n x 3n matrix over a keyframe's effectors (a chest the rig turns moves
    both hands); when the effectors it aims change (one's target starts to move with the pose, another's
    comes back) each learnt block, the blocks between effectors too, goes with its effectors, and a new
    effector starts from the identity."""
    from datapose.blender_addon.solver import _gain_over

    learnt = np.arange(36.0).reshape(6, 6)
    assert _gain_over(None, ("left_hand",))[1].tolist() == np.eye(3).tolist()
    assert _gain_over((("left_hand", "right_hand"), learnt), ("left_hand", "right_hand"))[1] is learnt
    names, gain = _gain_over((("left_hand", "right_hand"), learnt), ("right_hand", "left_foot", "left_hand"))
    assert names == ("right_hand", "left_foot", "left_hand")
    np.testing.assert_array_equal(gain[0:3, 0:3], learnt[3:6, 3:6])  # right hand's own
    np.testing.assert_array_equal(gain[0:3, 6:9], learnt[3:6, 0:3])  # the right hand's pull by the left's aim
    np.testing.assert_array_equal(gain[6:9, 0:3], learnt[0:3, 3:6])
    np.testing.assert_array_equal(gain[6:9, 6:9], learnt[0:3, 0:3])
    np.testing.assert_array_equal(gain[3:6], np.eye(9)[3:6])  # the new left foot: the identity
    np.testing.assert_array_equal(gain[:, 3:6], np.eye(9)[:, 3:6])


def test_a_control_is_carried_only_through_bones_moved_by_their_parents_alone(bpy, addon, shared_data, request):
    """On a control skeleton (``rigs.metarig_copy_controls``) each twin is carried rigidly by its parent
    twin, so a whole limb is set before one rig evaluation (``controls.posing_order``'s carriers). A twin
    that does not inherit its parent's rotation (a hinge) is carried by none, and the deforming bones still
    meet every empty within 1 mm (its move is read from the rig as evaluated). Nor is a twin with a
    constraint of its own (a Copy Rotation at 0.3) or a driver on its rotation, and neither carries the
    twin below it (it does not land where it is set)."""
    import sys

    controls = sys.modules["datapose.blender_addon.controls"]
    solver = sys.modules["datapose.blender_addon.solver"]

    def build(bpy, request, shared_data):
        ob = rigs.metarig_copy_controls(bpy, request.getfixturevalue("metarig"))
        ob.data.bones["c_forearm.L"].use_inherit_rotation = False
        return ob

    cell = Cell("metarig_copy_controls_hinged", build, **META)
    ob = prepare(bpy, addon, cell, request, shared_data)
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    assert max(misses_mm(bpy, ob, cell).values()) <= 1.0

    def carriers():
        depsgraph = bpy.context.view_layer.depsgraph
        found = controls.find_controls(ob, solver.CACHE[ob.name].problem.model, depsgraph)
        return controls.posing_order(depsgraph, ob, found).carrier

    carrier = carriers()
    assert carrier["c_upper_arm.L"] == "c_shoulder.L" and carrier["c_hand.L"] == "c_forearm.L"
    assert carrier["c_forearm.L"] is None and carrier["c_foot.R"] == "c_shin.R" and carrier["c_hand.R"] == "c_forearm.R"
    turn = ob.pose.bones["c_shin.R"].constraints.new('COPY_ROTATION')
    turn.target, turn.subtarget, turn.influence = ob, "c_shin.L", 0.3
    ob.pose.bones["c_forearm.R"].driver_add("rotation_quaternion", 1).driver.expression = "0.0"
    bpy.context.view_layer.update()
    carrier = carriers()
    assert carrier["c_shin.R"] is None and carrier["c_foot.R"] is None
    assert carrier["c_forearm.R"] is None and carrier["c_hand.R"] is None
    assert carrier["c_foot.L"] == "c_shin.L" and carrier["c_hand.L"] == "c_forearm.L"
