"""Generate keeps the user's other animation (real bpy, Rigify's human metarig).

On top of the blocking of ``test_addon_metarig`` (spine and forearms keyed
at 1, 15, 30) the user animates fingers (keys beyond the baked range, mixed
interpolation, a Cycles modifier), custom properties on a pose bone and on
the object, the scale of a bone DataPose drives and a rotation channel of
another rotation mode. Every such F-curve must reach the baked action
unchanged and once; the channels DataPose writes must be the bake's.

:func:`key_fingers` and :func:`assert_fingers_kept` are meant to be imported
by other tests that want to check the fingers survive a bake.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from datapose.blender_addon import convert

from .conftest import run
from .test_addon_metarig import REFERENCE, effector_misses_mm, key_user_action, rotate

FINGERS = ("f_index.01.L", "f_index.02.L", "thumb.01.R")
FINGER_KEYS = {1: 0.2, 8: 0.7, 22: 0.1, 40: 0.9}  # frame -> curl (rad); 40 is past the baked range 1..30
MID_FRAMES = (5, 11, 27, 35, 47)
KEY_ATTRS = ("co", "handle_left", "handle_right", "handle_left_type", "handle_right_type", "interpolation",
             "easing", "type", "back", "amplitude", "period")


# --- helpers (importable) ------------------------------------------------------------------------

def key_fingers(bpy, ob) -> None:
    """Key finger curls into ``ob``'s action at FINGER_KEYS, with a LINEAR key, an ELASTIC eased key,
    a vector handle, linear extrapolation and a Cycles modifier."""
    for frame, angle in FINGER_KEYS.items():
        for i, bone in enumerate(FINGERS):
            rotate(ob.pose.bones[bone], "X", angle * (i + 1))
            ob.pose.bones[bone].keyframe_insert("rotation_quaternion", frame=frame)
    fcurves = {(fc.data_path, fc.array_index): fc for fc in convert.object_fcurves(ob)}
    fc = fcurves['pose.bones["f_index.01.L"].rotation_quaternion', 1]
    fc.keyframe_points[1].interpolation = 'LINEAR'
    key = fc.keyframe_points[2]
    key.interpolation, key.easing, key.amplitude = 'ELASTIC', 'EASE_IN', 0.3
    fc.modifiers.new('CYCLES').mode_after = 'REPEAT_OFFSET'
    fc.update()
    fc = fcurves['pose.bones["f_index.02.L"].rotation_quaternion', 0]
    fc.keyframe_points[1].handle_right_type = 'VECTOR'
    fc.extrapolation = 'LINEAR'
    fc.update()


def finger_pose(bpy, ob, frame: int) -> dict[str, np.ndarray]:
    """Every finger bone's ``matrix_basis`` at ``frame`` (the scene's frame is restored)."""
    scene = bpy.context.scene
    current = scene.frame_current
    scene.frame_set(frame)
    pose = {pb.name: np.array(pb.matrix_basis) for pb in ob.pose.bones if pb.name.startswith(("f_", "thumb"))}
    scene.frame_set(current)
    return pose


def assert_fingers_kept(bpy, ob, user, frames=MID_FRAMES) -> None:
    """The fingers under ``ob``'s current (baked) action pose as under the user's action ``user`` at ``frames``."""
    adt = ob.animation_data
    baked, slot = adt.action, getattr(adt, "action_slot", None)
    got = {f: finger_pose(bpy, ob, f) for f in frames}
    adt.action = user
    user_slot = convert.find_slot(user, ob.datapose.original_slot)
    if user_slot is not None:
        adt.action_slot = user_slot
    try:
        for f in frames:
            want = finger_pose(bpy, ob, f)
            assert got[f].keys() == want.keys()
            for bone, m in want.items():
                np.testing.assert_allclose(got[f][bone], m, atol=1e-6, err_msg=f"{bone} at frame {f}")
    finally:
        adt.action = baked
        if slot is not None:
            adt.action_slot = slot


def key_properties(bpy, ob) -> None:
    """Key a pose-bone and an object custom property, the scale of ``hand.L`` (a bone DataPose drives)
    and ``forearm.L``'s unused Euler rotation (the bone is in QUATERNION mode)."""
    pb = ob.pose.bones["hand.L"]
    for frame, v in ((1, 0.0), (12, 1.0), (30, 0.5)):
        pb["IK_FK"] = v
        pb.keyframe_insert('["IK_FK"]', frame=frame)
        ob["mood"] = 2.0 * v
        ob.keyframe_insert('["mood"]', frame=frame)
        pb.scale = (1 + v / 10,) * 3
        pb.keyframe_insert("scale", frame=frame)
        ob.pose.bones["forearm.L"].rotation_euler = (v, 0.0, 0.0)
        ob.pose.bones["forearm.L"].keyframe_insert("rotation_euler", frame=frame)
    for fc in convert.object_fcurves(ob):
        if fc.data_path == '["mood"]':
            for k in fc.keyframe_points:
                k.interpolation = 'CONSTANT'


def record(fc) -> dict:
    """What a copy of ``fc`` must reproduce: every key's attributes, the curve's settings, its modifiers."""
    def plain(v):
        return tuple(v) if hasattr(v, "__len__") and not isinstance(v, str) else v

    mods = []
    for m in fc.modifiers:
        extra = {"CYCLES": ("mode_before", "mode_after"), "GENERATOR": ("poly_order", "coefficients"),
                 "ENVELOPE": ("reference_value",), "NOISE": ("strength", "phase"), "STEPPED": ("frame_step",)}
        mods.append((m.type, m.mute, m.influence, *(plain(getattr(m, a)) for a in extra.get(m.type, ())),
                     [(p.frame, p.min, p.max) for p in getattr(m, "control_points", ())]))
    return {"group": fc.group.name if fc.group else "", "extrapolation": fc.extrapolation, "mute": fc.mute,
            "keys": [tuple(plain(getattr(k, a)) for a in KEY_ATTRS) for k in fc.keyframe_points],
            "samples": [tuple(s.co) for s in fc.sampled_points], "modifiers": mods}


def records(fcurves) -> dict:
    return {(fc.data_path, fc.array_index): record(fc) for fc in fcurves}


def written_channels(ob) -> set:
    """(data_path, index) of every channel a bake writes on ``ob`` (rotation in each driven bone's mode,
    the root-motion bone's location)."""
    mapping = ob.datapose.mapping_dict()
    out = {(f'pose.bones["{convert.translation_bone(ob, mapping["pelvis"])}"].location', i) for i in range(3)}
    for bone in convert.driven_bones(convert.character_model(ob, mapping)):
        mode = ob.pose.bones[bone].rotation_mode
        path = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")
        out.update((f'pose.bones["{bone}"].{path}', i) for i in range(3 if path == "rotation_euler" else 4))
    return out


def assert_kept(ob, user) -> None:
    """The baked action holds each user F-curve DataPose does not write once and unchanged, and the bake's
    own curves for the rest."""
    written = written_channels(ob)
    mine = convert.action_fcurves(user, convert.find_slot(user, ob.datapose.original_slot))
    baked = convert.object_fcurves(ob)
    keys = [(fc.data_path, fc.array_index) for fc in baked]
    assert len(keys) == len(set(keys)), "duplicated F-curves"
    want = {k: v for k, v in records(mine).items() if k not in written}
    got = records(baked)
    assert set(got) == written | set(want)
    for k, v in want.items():
        assert got[k] == v, k
    replaced = [k for k in records(mine) if k in written]  # the blocking: the bake's values, not the user's
    assert replaced and all(got[k]["keys"] != records(mine)[k]["keys"] for k in replaced)


def user_value(ob, path: str, frame: float) -> float:
    fc = next(fc for fc in convert.action_fcurves(ob.datapose.original_action) if fc.data_path == path)
    return fc.evaluate(frame)


# --- tests ---------------------------------------------------------------------------------------

@pytest.fixture
def animated(bpy, addon, metarig, shared_data):
    """The metarig set up as in ``test_addon_metarig``, then fingers and properties animated, generated."""
    user = key_user_action(bpy, metarig)
    assert bpy.ops.datapose.auto_map() == {'FINISHED'}
    assert bpy.ops.datapose.setup_targets() == {'FINISHED'}
    assert bpy.ops.datapose.import_reference(filepath=str(shared_data / REFERENCE)) == {'FINISHED'}
    key_fingers(bpy, metarig)  # after Setup Targets: the DataPose keyframes stay 1, 15, 30
    key_properties(bpy, metarig)
    before = records(convert.object_fcurves(metarig))
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    return metarig, user, before


def test_generate_keeps_the_users_other_animation(bpy, addon, animated):
    ob, user, before = animated
    assert ob.animation_data.action.name == "metarig_DataPose"
    assert_kept(ob, user)
    baked = {(fc.data_path, fc.array_index) for fc in convert.object_fcurves(ob)}
    for path in ('pose.bones["hand.L"]["IK_FK"]', '["mood"]', 'pose.bones["hand.L"].scale',
                 'pose.bones["forearm.L"].rotation_euler', 'pose.bones["thumb.01.R"].rotation_quaternion'):
        assert (path, 0) in baked, path
    assert_fingers_kept(bpy, ob, user)
    scene = bpy.context.scene
    scene.frame_set(20)
    assert ob.pose.bones["hand.L"]["IK_FK"] == pytest.approx(user_value(ob, 'pose.bones["hand.L"]["IK_FK"]', 20))
    assert ob["mood"] == 2.0  # CONSTANT from frame 12
    assert max(effector_misses_mm(bpy, ob).values()) < 1.0  # the kept hand scale does not move the hand
    assert bpy.ops.datapose.restore_action() == {'FINISHED'}
    assert ob.animation_data.action == user
    assert records(convert.object_fcurves(ob)) == before


def test_regenerate_rebuilds_the_kept_curves_from_the_users_action(bpy, addon, animated):
    ob, user, _ = animated
    props = ob.datapose
    fc = next(fc for fc in convert.action_fcurves(user) if fc.data_path.endswith('"f_index.02.L"].rotation_quaternion'))
    fc.keyframe_points[2].co.y += 0.05  # the user edits the original action after the bake
    fc.update()
    edited = records(convert.action_fcurves(user))
    bpy.context.scene.frame_set(15)
    props.right_hand.location.z += 0.1  # dragged 10 cm at the keyframe
    bpy.context.view_layer.update()
    result, reports = run(bpy.ops.datapose.regenerate, addon)
    assert result == {'FINISHED'} and any("regenerated 1 moved target" in m for _, m in reports), reports
    assert_kept(ob, user)  # once each, and the edit picked up
    assert_fingers_kept(bpy, ob, user)
    assert bpy.ops.datapose.restore_action() == {'FINISHED'}
    assert records(convert.object_fcurves(ob)) == edited


def test_bake_action_copies_modifiers_and_samples(bpy, metarig):
    """The copy itself, on ``convert.bake_action``: modifiers of every kind, a curve baked to samples, and
    no keeping of the action being rebuilt."""
    from datapose.blender_addon.armature import skeleton_from_armature
    from datapose.core.mapping import resolve_mapping

    ob = metarig
    key_fingers(bpy, ob)
    pb = ob.pose.bones["hand.L"]
    for frame in range(1, 11):
        pb["wiggle"] = float(np.sin(frame))
        pb.keyframe_insert('["wiggle"]', frame=frame)
    user = ob.animation_data.action
    fcurves = {fc.data_path: fc for fc in convert.object_fcurves(ob) if fc.array_index == 0}
    fcurves['pose.bones["hand.L"]["wiggle"]'].convert_to_samples(1, 10)
    fc = fcurves['pose.bones["thumb.01.R"].rotation_quaternion']
    gen = fc.modifiers.new('GENERATOR')
    gen.poly_order, gen.use_additive = 2, True
    gen.coefficients = (0.1, 0.2, 0.3)
    env = fc.modifiers.new('ENVELOPE')
    env.reference_value = 0.5
    for frame in (1, 20):
        env.control_points.add(frame)
    env.control_points.foreach_set("min", (-1.0, -0.5))  # point.min = ... crashes Blender (see convert._copy_points)
    env.control_points.foreach_set("max", (1.0, 2.0))
    fc.modifiers.new('NOISE').strength = 0.4
    stepped = fc.modifiers.new('STEPPED')
    stepped.frame_step, stepped.mute = 3.0, True
    mapping = resolve_mapping(skeleton_from_armature(ob))
    model = convert.character_model(ob, mapping)
    keep = convert.object_fcurves(ob)  # none of them a channel DataPose writes
    want = records(keep)
    q = np.zeros((3, model.dof))
    times = {}
    for label, kept in (("without", ()), ("with", keep)):
        start = time.perf_counter()
        action = convert.bake_action(ob, model, q, [1, 15, 30], name=f"bake_{label}", keep=kept, assign=False)
        times[label] = (time.perf_counter() - start) * 1000
    got = records(convert.action_fcurves(action))
    assert len(got) == len(convert.action_fcurves(action))
    for k, v in want.items():
        assert got[k] == v, k
    assert len(got[('pose.bones["hand.L"]["wiggle"]', 0)]["samples"]) == 9  # [1, 10)
    print(f"metarig bake: {times['without']:.1f} ms, keeping {len(keep)} F-curves {times['with']:.1f} ms")
    with pytest.raises(ValueError, match="cannot keep"):
        convert.bake_action(ob, model, q, [1, 15, 30], action=action, keep=convert.action_fcurves(action))
    assert ob.animation_data.action == user and records(convert.object_fcurves(ob)) == want


def test_a_scale_or_offset_that_moves_the_body_is_keyed_at_rest(bpy, addon, metarig, shared_data):
    """The user's blocking scales the spine (1.15 at frame 15) and moves a shoulder off its rest
    (location keyed at 30): the body model has fixed bone lengths and offsets, so the baked action keys
    those channels at rest and the hands meet their targets (before: 106 mm off at frame 15); the
    user's action keeps its keys, and Restore brings them back."""
    user = key_user_action(bpy, metarig)
    spine, shoulder = metarig.pose.bones["spine.001"], metarig.pose.bones["shoulder.L"]
    for frame, s in ((1, 1.0), (15, 1.15), (30, 1.0)):
        spine.scale = (s, s, s)
        spine.keyframe_insert("scale", frame=frame)
        shoulder.location = (0.0, 0.0, 0.05 if frame == 30 else 0.0)
        shoulder.keyframe_insert("location", frame=frame)
    before = records(convert.object_fcurves(metarig))
    assert bpy.ops.datapose.auto_map() == {'FINISHED'}
    assert bpy.ops.datapose.import_reference(filepath=str(shared_data / REFERENCE)) == {'FINISHED'}
    assert bpy.ops.datapose.setup_targets() == {'FINISHED'}
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    assert max(effector_misses_mm(bpy, metarig).values()) < 1.0
    baked = {(fc.data_path, fc.array_index): fc for fc in convert.object_fcurves(metarig)}
    for path, rest in (('pose.bones["spine.001"].scale', 1.0), ('pose.bones["shoulder.L"].location', 0.0)):
        for i in range(3):
            assert {k.co[1] for k in baked[path, i].keyframe_points} == {rest}, (path, i)
    assert records(convert.action_fcurves(user)) == before  # the user's own action is untouched
    assert bpy.ops.datapose.restore_action() == {'FINISHED'}
    assert records(convert.object_fcurves(metarig)) == before


def test_bone_paths_read_and_write_names_with_quotes_and_backslashes(bpy, metarig):
    """One reading of pose-bone data paths (``convert.bone_path`` / ``path_bone``), names escaped as
    Blender escapes them: a bone above the body named with a quote and a backslash, keyed, is seen
    as animated (``_above_moves`` used to compare unescaped names, so it was not)."""
    ob = metarig
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    root = ob.data.edit_bones.new('ro"o\\t')
    root.head, root.tail = (0.0, 0.0, 0.0), (0.0, 0.3, 0.0)
    ob.data.edit_bones["spine"].parent = root
    bpy.ops.object.mode_set(mode='OBJECT')
    name = 'ro"o\\t'
    assert not convert._above_moves(ob, "spine")
    ob.pose.bones[name].keyframe_insert("location", frame=1)
    paths = [fc.data_path for fc in convert.object_fcurves(ob)]
    assert paths == [convert.bone_path(name, "location")] * 3
    assert convert.path_bone(paths[0]) == (name, "location")
    assert convert.path_bone(convert.bone_path(name, '["IK_FK"]')) == (name, '["IK_FK"]')
    assert convert.path_bone("location") is None
    assert convert._above_moves(ob, "spine")
