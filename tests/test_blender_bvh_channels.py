"""Blender's own BVH importer (``bpy.ops.import_anim.bvh``) on files with position channels on every
joint: a 6-channel rewrite of CMU 115_10 and what ``retarget`` and ``generate`` write onto it read back
in Blender at the joint positions core.bvh reads (bones not doubled, nothing collapsed to zero).
Blender reads every position channel as replacing the OFFSET; so does core.bvh with
``position_channels="replace"``, also on the CC base file whose root adds."""

from __future__ import annotations

import json

import numpy as np

from core.bvh import read_bvh, with_position_channels, write_bvh
from core.cli import character_model, main
from core.targets import EFFECTORS
from datapose.blender_addon.armature import BLENDER_TO_CORE

CHARACTER = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
SOURCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
CC = "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh"
CMU_UNIT = 0.056444  # metres per CMU unit
CC_UNIT = 0.01


def blender_positions(bpy, path, scale, frames) -> tuple[list, np.ndarray]:
    """Bone names and head positions (len(frames), bones, 3) in file units, core axes (Y up), of the
    armature Blender's importer makes of ``path``; ``frames`` are BVH frame indices (Blender's + 1)."""
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, rotate_mode='NATIVE',
                            axis_forward='-Z', axis_up='Y')
    ob = bpy.context.object
    assert ob.type == 'ARMATURE'
    names = [pb.name for pb in ob.pose.bones]
    out = []
    for f in frames:
        bpy.context.scene.frame_set(f + 1)
        out.append([BLENDER_TO_CORE @ np.array(ob.matrix_world @ pb.head) for pb in ob.pose.bones])
    bpy.data.objects.remove(ob)
    return names, np.array(out) / scale


def assert_blender_reads_like_core(bpy, path, scale, frames, position_channels="auto") -> float:
    clip = read_bvh(path, position_channels)
    names, got = blender_positions(bpy, path, scale, frames)
    _, pos = clip.to_motion().world()
    want = pos[frames][:, [clip.skeleton.index(n) for n in names]]
    assert len(names) == int((~clip.skeleton.end_site).sum())
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 / scale)  # 0.1 mm, float32 in Blender
    return float(np.abs(got - want).max() * scale * 1000)


def test_six_channel_files_in_blenders_importer(bpy, shared_data, tmp_path):
    six = tmp_path / "character_6ch.bvh"
    write_bvh(six, with_position_channels(read_bvh(shared_data / CHARACTER)))
    frames = [0, 21, 48, 84]
    errors = {"rewrite": assert_blender_reads_like_core(bpy, six, CMU_UNIT, frames)}
    # ... and that is the original's motion (core reads both alike, Blender the rewrite like core)
    _, original = read_bvh(shared_data / CHARACTER).to_motion().world()
    np.testing.assert_allclose(read_bvh(six).to_motion().world()[1], original, rtol=0, atol=1e-9)

    retargeted = tmp_path / "retargeted.bvh"
    assert main(["retarget", str(shared_data / SOURCE), "--character", str(six), "--out", str(retargeted)]) == 0
    errors["retarget"] = assert_blender_reads_like_core(bpy, retargeted, CMU_UNIT, [0, 30, 60, 99])

    clip = read_bvh(shared_data / CHARACTER)
    model = character_model(clip)[0]
    keys = [{"frame": f, "reference_frame": r,
             "targets": {e: {"position": original[f, model.joint[e]].tolist()} for e in EFFECTORS}}
            for f, r in zip(frames, [0, 24, 56, 90], strict=True)]
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps({"keyframes": keys}))
    generated = tmp_path / "generated.bvh"
    assert main(["generate", "--character", str(six), "--reference", str(shared_data / SOURCE), "--targets",
                 str(targets), "--out", str(generated), "--report", str(tmp_path / "report.json")]) == 0
    errors["generate"] = assert_blender_reads_like_core(bpy, generated, CMU_UNIT, [0, 21, 48, 84, 60])
    written = read_bvh(generated)
    assert set(written.position_mode) == {"replace", None}
    col = len(written.channels[0])  # the second joint's positions are its OFFSET, not 0
    assert np.array_equal(written.values[:, col:col + 3], np.tile(written.skeleton.offsets[1], (85, 1)))
    print("Blender importer vs core.bvh, 6-channel files (max mm):", {k: round(v, 5) for k, v in errors.items()})


def test_blender_replaces_where_the_cc_root_adds(bpy, shared_data):
    """On the CC base file Blender puts the hips at Yposition, not OFFSET + Yposition: core.bvh's
    "replace" reading; auto (add) is ≈ 105 cm higher."""
    frames = [0, 100, 214]
    assert_blender_reads_like_core(bpy, shared_data / CC, CC_UNIT, frames, position_channels="replace")
    clip = read_bvh(shared_data / CC)
    assert clip.position_mode[0] == "add"
    names, got = blender_positions(bpy, shared_data / CC, CC_UNIT, frames)
    _, pos = clip.to_motion().world()
    lift = pos[frames][:, [clip.skeleton.index(n) for n in names]] - got
    np.testing.assert_allclose(lift, np.broadcast_to(clip.skeleton.offsets[0], lift.shape), atol=1e-2)
