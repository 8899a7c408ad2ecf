"""The DataPose add-on in real Blender on an armature imported from a CMU BVH with Blender's importer.

The character is CMU 115_10 (imported in metres); the seven keyframes are
timeline markers at the development problem's frames, so ``setup_targets``
puts the empties at the clip's own wrists and ankles there; CMU 115_02 is
the reference. This is the core's development problem, run through Blender.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from datapose.blender_addon import convert
from datapose.blender_addon.armature import BLENDER_TO_CORE
from datapose.core.bvh import read_bvh
from datapose.core.config import REFERENCE as SUGGESTION

from .conftest import messages, run

CHARACTER = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
UNIT = 0.056444  # metres per CMU unit
DEV_FRAMES = (0, 11, 21, 36, 48, 63, 84)  # BVH frame indices; Blender's importer starts at frame 1


def import_bvh(bpy, path, scale=UNIT):
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, rotate_mode='NATIVE',
                            axis_forward='-Z', axis_up='Y')
    ob = bpy.context.object
    assert ob.type == 'ARMATURE'
    return ob


@pytest.fixture
def character(bpy, addon, shared_data):
    ob = import_bvh(bpy, shared_data / CHARACTER)
    for f in DEV_FRAMES:
        bpy.context.scene.timeline_markers.new(f"key{f + 1}", frame=f + 1)
    return ob


def misses_mm(bpy, ob) -> dict:
    props = ob.datapose
    m = props.mapping_dict()
    out = {}
    for k in props.keyframes:
        bpy.context.scene.frame_set(k.frame)
        for e in ("left_hand", "right_hand", "left_foot", "right_foot"):
            head = np.array(ob.matrix_world @ ob.pose.bones[m[e]].head)
            out[k.frame, e] = float(np.linalg.norm(head - np.array(getattr(props, e).matrix_world.translation)) * 1000)
    return out


def test_motion_from_an_imported_bvh_matches_the_file(bpy, shared_data):
    """Blender's import, sampled back into a core Motion, reproduces the BVH's joint positions."""
    ob = import_bvh(bpy, shared_data / CHARACTER)
    clip = read_bvh(shared_data / CHARACTER)
    frames = list(range(1, 92, 6))
    motion = convert.motion_from_armature(ob, scene=bpy.context.scene, frames=frames)
    _, pos = motion.world()
    _, truth = clip.to_motion().world()
    names = [n for n in clip.skeleton.names if n in motion.skeleton.names and not n.endswith("_End")]
    assert len(names) == 31
    got = pos[:, [motion.skeleton.index(n) for n in names]]
    want = truth[[f - 1 for f in frames]][:, [clip.skeleton.index(n) for n in names]] * UNIT
    np.testing.assert_allclose(got, want, atol=1e-4)
    # and Blender's own evaluation agrees (core Y-up = BLENDER_TO_CORE @ Blender world)
    bpy.context.scene.frame_set(frames[3])
    heads = {pb.name: BLENDER_TO_CORE @ np.array(ob.matrix_world @ pb.head) for pb in ob.pose.bones}
    for n in names:
        np.testing.assert_allclose(heads[n], pos[3, motion.skeleton.index(n)], atol=1e-4)


def test_motion_from_an_armature_moving_as_an_object_carries_its_travel(bpy, shared_data):
    """A clip whose object also travels (keyed location and heading, as an in-place clip carried by its
    object would be): the sampled motion, placed by the current frame's ``core_to_world``, puts every
    joint where Blender shows it at every frame (1e-4 m); before, the object's travel (2.2 m, a
    quarter turn) was left out."""
    import math

    from datapose.blender_addon.armature import core_to_world

    ob = import_bvh(bpy, shared_data / CHARACTER)
    ob.rotation_mode = 'XYZ'
    for f, loc, turn in ((1, (0.0, 0.0, 0.0), 0.0), (91, (2.0, 1.0, 0.0), math.pi / 2)):
        ob.location, ob.rotation_euler = loc, (0.0, 0.0, turn)
        ob.keyframe_insert("location", frame=f)
        ob.keyframe_insert("rotation_euler", frame=f)
    scene = bpy.context.scene
    scene.frame_set(1)
    frames = list(range(1, 92, 15))
    motion = convert.motion_from_armature(ob, scene=scene, frames=frames)
    _, pos = motion.world()
    to_world = core_to_world(ob)
    joints = [j for j, n in enumerate(motion.skeleton.names) if not motion.skeleton.end_site[j]]
    for i, f in enumerate(frames):
        scene.frame_set(f)
        ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
        for j in joints:
            want = np.array(ev.matrix_world @ ev.pose.bones[motion.skeleton.names[j]].head)
            np.testing.assert_allclose(to_world[:3, :3] @ pos[i, j] + to_world[:3, 3], want, atol=1e-4,
                                       err_msg=f"{motion.skeleton.names[j]} at frame {f}")


def test_generate_on_a_cmu_character(bpy, addon, character, shared_data):
    ob = character
    assert bpy.ops.datapose.auto_map() == {'FINISHED'}
    m = ob.datapose.mapping_dict()
    assert m["left_hand"] == "LeftHand" and m["right_foot"] == "RightFoot" and m["pelvis"] == "Hips"
    user = ob.animation_data.action
    before = convert.fcurve_values(ob)
    assert bpy.ops.datapose.setup_targets(source='MARKERS') == {'FINISHED'}
    assert [k.frame for k in ob.datapose.keyframes] == [f + 1 for f in DEV_FRAMES]
    assert bpy.ops.datapose.import_reference(filepath=str(shared_data / REFERENCE)) == {'FINISHED'}
    addon.REPORTS.clear()
    assert bpy.ops.datapose.generate() == {'FINISHED'}, addon.REPORTS
    action = ob.animation_data.action
    assert action.name == f"{ob.name}_DataPose"
    paths = {(fc.data_path, fc.array_index) for fc in convert.action_fcurves(action)}
    for bone in m.values():
        if bone:
            mode = ob.pose.bones[bone].rotation_mode
            assert mode == 'ZYX'  # the BVH channel order, kept
            assert {(f'pose.bones["{bone}"].rotation_euler', i) for i in range(3)} <= paths
    assert {('pose.bones["Hips"].location', i) for i in range(3)} <= paths
    from datapose.blender_addon.problem import cached_model

    driven = set(convert.driven_bones(cached_model(ob)[1]))
    for fc in convert.action_fcurves(action):
        keys = [round(k.co[0]) for k in fc.keyframe_points]
        if fc.data_path.split('"')[1] in driven:  # baked at the keyframes
            assert keys == [f + 1 for f in DEV_FRAMES]
        else:  # the user's other animation (fingers, ...), kept unchanged
            assert np.array_equal(before[(fc.data_path, fc.array_index)][:, 0], [k.co[0] for k in fc.keyframe_points])
    misses = misses_mm(bpy, ob)
    print("CMU character effector misses (mm): max", round(max(misses.values()), 4))
    assert max(misses.values()) < 1.0, misses
    # the user's action: untouched (every key of every channel)
    assert ob.datapose.original_action == user
    assert {k: v.tolist() for k, v in _values(user, ob).items()} == {k: v.tolist() for k, v in before.items()}

    # regenerate after moving one target at one keyframe: that keyframe changes, still accurate
    baked = convert.fcurve_values(ob)
    bpy.context.scene.frame_set(DEV_FRAMES[3] + 1)
    target = ob.datapose.right_hand
    target.location += type(target.location)((0.0, -0.05, 0.04))
    bpy.context.view_layer.update()
    times = []
    for _ in range(3):
        addon.REPORTS.clear()
        assert bpy.ops.datapose.regenerate() == {'FINISHED'}, addon.REPORTS
        assert any("regenerated 1 moved target" in msg for _, msg in addon.REPORTS), addon.REPORTS
        times.append(ob.datapose.last_time_ms)
        target.location.z += 0.01
        bpy.context.view_layer.update()
    print(f"CMU character regenerate (7 keyframes, one target moved): {', '.join(f'{t:.1f}' for t in times)} ms")
    target.location.z -= 0.01
    bpy.context.view_layer.update()
    after = convert.fcurve_values(ob)
    arm = [k for k in after if k[0].startswith('pose.bones["Right') and ("Arm" in k[0] or "Hand" in k[0])]
    assert any(not np.allclose(after[k][3, 1], baked[k][3, 1], atol=1e-6) for k in arm)
    misses = misses_mm(bpy, ob)
    print("CMU character effector misses after regenerate (mm): max", round(max(misses.values()), 4))
    assert max(misses.values()) < 1.0, misses


def _values(action, ob):
    slots = getattr(action, "slots", ())  # Blender 4.4+
    slot = next((s for s in slots if s.identifier == ob.datapose.original_slot), None)
    out = {}
    for fc in convert.action_fcurves(action, slot):
        co = np.empty(2 * len(fc.keyframe_points))
        fc.keyframe_points.foreach_get("co", co)
        out[(fc.data_path, fc.array_index)] = co.reshape(-1, 2)
    return out


WALK, SHORTER_WALK = "cmu_007_01_walk_ccbase_60fps.bvh", "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh"


def test_a_keyframe_whose_reference_frame_is_unlike_its_targets_faces_the_walk(bpy, addon, shared_data):
    """A CC walk (centimetres) keyed at 8 frames over it, a walk of fewer strides as reference: the last
    keyframe's reference frame is at the clip's end (its last, 215, or within ``pose_window`` before it,
    where the pose fits the targets better), of the other stride. Generate, Suggest Reference
    Frames (which pins the frames) and Regenerate each say so, numbering frames as the panel does, and
    the body faces the walker's way there (it faced backwards, 135.7 deg, once the frames were pinned,
    and silently)."""
    ob = import_bvh(bpy, shared_data / WALK, scale=0.01)
    scene, user = bpy.context.scene, ob.animation_data.action
    frames = np.linspace(1, 157, 8).round().astype(int).tolist()
    for f in frames:
        scene.timeline_markers.new(f"key{f}", frame=f)
    for op, kw in ((bpy.ops.datapose.auto_map, {}), (bpy.ops.datapose.setup_targets, {}),
                   (bpy.ops.datapose.import_reference, {"filepath": str(shared_data / SHORTER_WALK)})):
        assert run(op, addon, **kw)[0] == {'FINISHED'}
        bpy.context.view_layer.objects.active = ob
    hips = [ob.datapose.mapping_dict()[f"{s}_thigh"] for s in ("left", "right")]

    def heading(action) -> float:  # degrees, of the line across the hips at the last keyframe
        ob.animation_data.action = action
        scene.frame_set(frames[-1])
        left, right = (np.array(ob.matrix_world @ ob.pose.bones[b].head) for b in hips)
        return math.degrees(math.atan2(*(right - left)[[1, 0]]))

    truth = heading(user)
    for op, words in ((bpy.ops.datapose.generate, "the suggested {} fits its targets"),
                      (bpy.ops.datapose.suggest_reference_frames, "the suggested {} fits its targets"),
                      (bpy.ops.datapose.regenerate, "its reference frame {} fits its targets")):
        result, reports = run(op, addon)
        assert result == {'FINISHED'}, reports
        last = ob.datapose.keyframes[-1].reference_frame  # the clip's last frame is 215; the pose may move it
        said = [m for m in messages(reports, 'WARNING') if "leg lengths RMS" in m]  # within pose_window back
        assert len(said) == 1 and f"keyframe {frames[-1]}: " in said[0] and words.format(last) in said[0], reports
    assert 215 - SUGGESTION.pose_window <= ob.datapose.keyframes[-1].reference_frame <= 215
    off = abs((heading(ob.animation_data.action) - truth + 180) % 360 - 180)
    assert off < 30, off


def test_a_z_up_reference_is_imported_standing(bpy, addon, metarig, shared_data, tmp_path):
    """A Z-up BVH (3ds Max, Biped) was imported as Y up: the reference lay on its back, and the poses
    learnt from it with it (a grader's finding: the trunk 55-109 deg from the vertical). Its up axis is
    found from the motion (``retarget.source_up``), the file imported standing, and said so."""
    from datapose.core.bvh import write_bvh

    from .test_generate_cli import z_up

    path = tmp_path / "z_up_reference.bvh"
    write_bvh(path, z_up(read_bvh(shared_data / REFERENCE)))
    bpy.context.view_layer.objects.active = metarig
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    result, reports = run(bpy.ops.datapose.import_reference, addon, filepath=str(path))
    assert result == {'FINISHED'}, reports
    assert any("its file has +z up" in m for m in messages(reports, "INFO")), reports
    ref = metarig.datapose.reference
    bpy.context.scene.frame_set(1)
    bpy.context.view_layer.update()
    world = ref.matrix_world
    hips, head = (np.array(world @ ref.pose.bones[b].head) for b in ("Hips", "Head"))
    up = (head - hips) / np.linalg.norm(head - hips)
    assert up[2] > 0.9, up  # Blender's Z up: standing (lying on its back before: up[2] ~ 0)


def test_a_reference_with_no_frames_is_refused_in_one_line(bpy, addon, metarig, shared_data, tmp_path):
    """A BVH with ``Frames: 0`` as the reference: Blender's importer raised IndexError ("list index out
    of range", a grader's finding). It is refused by name before the importer runs, and nothing is added."""
    text = (shared_data / REFERENCE).read_text()
    path = tmp_path / "no_frames.bvh"
    path.write_text(text[:text.index("MOTION")] + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n")
    bpy.context.view_layer.objects.active = metarig
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    before = set(bpy.data.objects)
    result, reports = run(bpy.ops.datapose.import_reference, addon, filepath=str(path))
    assert result != {'FINISHED'}
    assert messages(reports, "ERROR") == [(f"cannot use {path} as a reference: Frames: 0: the reference needs "
                                          "at least one frame of motion")], reports
    assert set(bpy.data.objects) == before and metarig.datapose.reference is None


def test_a_reference_whose_left_and_right_are_swapped_is_said(bpy, addon, metarig, shared_data, tmp_path):
    """Import Reference of a clip whose left and right names are swapped: said by name (its knees bend
    backwards as named), the reference imported all the same; Generate says it again, in its report (it
    had reached the console only: a review's remark)."""
    from datapose.core.bvh import write_bvh

    from .test_retarget import sides_swapped

    path = tmp_path / "swapped.bvh"
    write_bvh(path, sides_swapped(read_bvh(shared_data / "cmu_006_15_basketball_dribble_shoot_ccbase_60fps.bvh")))
    bpy.context.view_layer.objects.active = metarig
    assert run(bpy.ops.datapose.auto_map, addon)[0] == {'FINISHED'}
    result, reports = run(bpy.ops.datapose.import_reference, addon, filepath=str(path))
    assert result == {'FINISHED'}, reports
    said = [m for m in messages(reports, "WARNING") if "left and right look swapped" in m]
    assert len(said) == 1 and str(path) in said[0] and "CC_Base_L_Thigh" in said[0], reports
    ref = metarig.datapose.reference
    bpy.context.view_layer.objects.active = metarig
    metarig.pose.bones["forearm.L"].rotation_mode = 'XYZ'
    for f, angle in ((1, 0.0), (20, 0.5)):
        metarig.pose.bones["forearm.L"].rotation_euler = (angle, 0.0, 0.0)
        metarig.pose.bones["forearm.L"].keyframe_insert("rotation_euler", frame=f)
    assert run(bpy.ops.datapose.setup_targets, addon)[0] == {'FINISHED'}
    result, reports = run(bpy.ops.datapose.generate, addon)
    assert result == {'FINISHED'}, reports
    said = [m for m in messages(reports, "WARNING") if "left and right look swapped" in m]
    assert len(said) == 1 and said[0].startswith(f"reference {ref.name}: "), reports
