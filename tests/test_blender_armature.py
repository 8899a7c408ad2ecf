"""blender_addon.armature against real Blender armatures (bpy, no mocks)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datapose.blender_addon.armature import (
    BLENDER_TO_CORE,
    core_frame,
    core_to_world,
    skeleton_from_armature,
    transform_refusal,
    world_to_core,
)
from datapose.core.errors import DataPoseError

REPO = Path(__file__).resolve().parents[1]
BVH_115_02 = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"


# --- helpers -------------------------------------------------------------------------------------

def bvh_rest_positions(path: Path) -> dict[str, np.ndarray]:
    """Rest positions of a BVH hierarchy straight from its OFFSET lines.

    End sites are named ``<joint>_End``, like the tail joints of leaf bones.
    """
    positions: dict[str, np.ndarray] = {}
    stack: list[str] = []      # names of the open blocks
    pending: str | None = None
    for line in path.read_text().splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "MOTION":
            break
        if tok[0] in ("ROOT", "JOINT"):
            pending = tok[1]
        elif tok[0] == "End":
            pending = stack[-1] + "_End"
        elif tok[0] == "{":
            stack.append(pending)
        elif tok[0] == "}":
            stack.pop()
        elif tok[0] == "OFFSET":
            name = stack[-1]
            parent = positions[stack[-2]] if len(stack) > 1 else np.zeros(3)
            positions[name] = parent + np.array([float(v) for v in tok[1:4]])
    return positions


def blender_world_heads_tails(ob) -> dict[str, np.ndarray]:
    """Bone heads (and ``<bone>_End`` tails of leaf bones) in core Y-up world, from Blender's matrices."""
    m = np.array(ob.matrix_world)
    out = {}
    for b in ob.data.bones:
        out[b.name] = BLENDER_TO_CORE @ (m[:3, :3] @ np.array(b.head_local) + m[:3, 3])
        if not b.children:
            out[b.name + "_End"] = BLENDER_TO_CORE @ (m[:3, :3] @ np.array(b.tail_local) + m[:3, 3])
    return out


def rest_positions(sk) -> dict[str, np.ndarray]:
    _, pos = sk.rest_pose()
    return dict(zip(sk.names, pos))


def assert_is_rotation(r, atol=1e-9):
    r = np.asarray(r)
    np.testing.assert_allclose(np.swapaxes(r, -1, -2) @ r, np.broadcast_to(np.eye(3), r.shape), atol=atol)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=atol)


def import_cmu(bpy, path: Path, scale: float = 1.0):
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, rotate_mode='NATIVE',
                            axis_forward='-Z', axis_up='Y')
    ob = bpy.context.object
    assert ob is not None and ob.type == 'ARMATURE'
    return ob


# --- pure ----------------------------------------------------------------------------------------

def test_blender_to_core_axes():
    # Blender Z up -> core Y up; Blender -Y (front) -> core +Z; X unchanged.
    np.testing.assert_allclose(BLENDER_TO_CORE @ [0, 0, 1], [0, 1, 0])
    np.testing.assert_allclose(BLENDER_TO_CORE @ [0, -1, 0], [0, 0, 1])
    np.testing.assert_allclose(BLENDER_TO_CORE @ [1, 0, 0], [1, 0, 0])
    assert_is_rotation(BLENDER_TO_CORE)


def test_import_is_light():
    """Importing the extension root and the armature module never imports bpy."""
    code = (
        "import importlib.util, sys\n"
        f"root = {str(REPO)!r}\n"
        "spec = importlib.util.spec_from_file_location('datapose', root + '/__init__.py',"
        " submodule_search_locations=[root])\n"
        "m = importlib.util.module_from_spec(spec); sys.modules['datapose'] = m\n"
        "spec.loader.exec_module(m)\n"
        "import datapose.blender_addon.armature, datapose.core.skeleton\n"
        "assert 'bpy' not in sys.modules, 'bpy imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --- Rigify human metarig -----------------------------------------------------------------------

def test_metarig_names_parents_and_rest_fk(metarig):
    ob = metarig
    bones = ob.data.bones
    sk = skeleton_from_armature(ob)

    leaves = [b.name for b in bones if not b.children]
    assert set(sk.names) == {b.name for b in bones} | {n + "_End" for n in leaves}
    assert len(sk) == len(bones) + len(leaves)
    assert sk.end_site.sum() == len(leaves)

    for b in bones:
        j = sk.index(b.name)
        assert not sk.end_site[j]
        if b.parent is None:
            assert sk.parents[j] == -1
        else:
            assert sk.names[sk.parents[j]] == b.parent.name
    for n in leaves:
        e = sk.index(n + "_End")
        assert sk.end_site[e] and sk.names[sk.parents[e]] == n
        np.testing.assert_allclose(sk.rest_rotations[e], np.eye(3), atol=1e-12)

    expected = blender_world_heads_tails(ob)
    got = rest_positions(sk)
    for name, p in expected.items():
        np.testing.assert_allclose(got[name], p, atol=1e-6, err_msg=name)

    # World rest rotations are the bone frames (Y axis along the bone), in Y-up space.
    rot, _ = sk.rest_pose()
    assert_is_rotation(rot)
    for b in bones:
        # Blender's float32 bone matrices are orthonormal only to a few 1e-6.
        r_expected = BLENDER_TO_CORE @ np.array(b.matrix_local)[:3, :3]
        np.testing.assert_allclose(rot[sk.index(b.name)], r_expected, atol=1e-5, err_msg=b.name)


def world_of(ob, sk) -> dict[str, np.ndarray]:
    """The core skeleton's rest joints placed in the world by ``core_to_world`` (core Y-up axes)."""
    to_world = core_to_world(ob)
    return {n: BLENDER_TO_CORE @ (to_world[:3, :3] @ p + to_world[:3, 3]) for n, p in rest_positions(sk).items()}


def test_metarig_follows_object_transform(metarig, bpy):
    """Moved, tilted and scaled ×1.5, the object's skeleton is its armature space stood upright and
    scaled (child offsets ×1.5, the same rest rotations below the roots), and ``core_to_world`` puts
    it on Blender's world heads and tails."""
    ob = metarig
    before = skeleton_from_armature(ob)
    ob.location = (0.5, -2.0, 0.25)
    ob.rotation_euler = (0.2, -0.4, 1.1)
    ob.scale = (1.5, 1.5, 1.5)
    bpy.context.view_layer.update()
    after = skeleton_from_armature(ob)
    placed = world_of(ob, after)
    for name, p in blender_world_heads_tails(ob).items():
        np.testing.assert_allclose(placed[name], p, atol=1e-6, err_msg=name)
    roots = after.parents < 0
    np.testing.assert_allclose(after.rest_rotations[~roots], before.rest_rotations[~roots], atol=1e-9)
    np.testing.assert_allclose(after.offsets[~roots], 1.5 * before.offsets[~roots], atol=1e-6)


def test_turning_about_the_vertical_and_moving_leave_the_core_skeleton_unchanged(metarig, bpy):
    """The core world is the armature's own (upright) space: an object turned about the world's
    vertical and moved has the same skeleton (so the same solve) as one that is not; its targets
    come in through ``world_to_core`` at its matrix."""
    before = skeleton_from_armature(metarig)
    metarig.rotation_euler, metarig.location = (0.0, 0.0, 2.1), (3.0, -1.5, 0.4)
    bpy.context.view_layer.update()
    after = skeleton_from_armature(metarig)
    np.testing.assert_allclose(after.offsets, before.offsets, atol=1e-9)
    np.testing.assert_allclose(after.rest_rotations, before.rest_rotations, atol=1e-9)
    np.testing.assert_allclose(core_frame(metarig), np.eye(4) @ np.block([[BLENDER_TO_CORE, np.zeros((3, 1))],
                                                                          [np.zeros((1, 3)), np.ones((1, 1))]]),
                               atol=1e-9)
    placed = world_of(metarig, after)
    for name, p in blender_world_heads_tails(metarig).items():
        np.testing.assert_allclose(placed[name], p, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("scale, rotation", [((1.0, 2.0, 0.5), (0.0, 0.0, 0.7)), ((-1.0, 1.0, 1.0), (0.0, 0.0, 0.0)),
                                             ((-0.5, 0.5, 0.5), (0.4, -0.3, 1.1))])
def test_scaled_or_mirrored_object_is_a_similarity_of_the_armature_space(metarig, bpy, scale, rotation):
    """Non-uniform or mirrored object scale: the core skeleton is the armature space placed by a similarity
    (rigid bone frames, proper rotations), and core_to_world maps it onto Blender's world heads and tails;
    the core's vertical is the world's."""
    ob = metarig
    ob.scale, ob.rotation_euler, ob.location = scale, rotation, (0.3, -0.2, 0.1)
    bpy.context.view_layer.update()
    assert transform_refusal(ob) is None
    sk = skeleton_from_armature(ob)
    assert_is_rotation(sk.rest_rotations)
    frame = core_frame(ob)
    s = np.linalg.svd(frame[:3, :3], compute_uv=False)
    np.testing.assert_allclose(s, s[0], rtol=1e-9)  # a similarity
    assert np.linalg.det(frame[:3, :3]) > 0
    to_world = core_to_world(ob)
    np.testing.assert_allclose(world_to_core(ob) @ to_world, np.eye(4), atol=1e-9)
    got = rest_positions(sk)
    for name, p in blender_world_heads_tails(ob).items():
        np.testing.assert_allclose(BLENDER_TO_CORE @ (to_world[:3, :3] @ got[name] + to_world[:3, 3]), p,
                                   atol=1e-6, err_msg=name)
    # core up (Y) is world up (Z): core_to_world maps it onto the world's vertical
    up = to_world[:3, :3] @ np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(up / np.linalg.norm(up), [0.0, 0.0, 1.0], atol=1e-9)


def test_an_upside_down_object_stands_upright_in_the_core(metarig, bpy):
    """An object turned 180° about a horizontal axis: the core still stands its armature space upright
    (the world's vertical is the core's Y) and ``core_to_world`` places it on the world's bones."""
    metarig.rotation_euler = (math.pi, 0.0, 0.3)
    bpy.context.view_layer.update()
    sk = skeleton_from_armature(metarig)
    up = core_to_world(metarig)[:3, :3] @ np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(up / np.linalg.norm(up), [0.0, 0.0, 1.0], atol=1e-6)  # float32 matrix_world
    placed = world_of(metarig, sk)
    for name, p in blender_world_heads_tails(metarig).items():
        np.testing.assert_allclose(placed[name], p, atol=1e-6, err_msg=name)


def test_shearing_or_zero_scale_is_refused(metarig, bpy):
    metarig.scale, metarig.rotation_euler = (1.0, 2.0, 0.5), (0.4, 0.0, 0.0)
    bpy.context.view_layer.update()
    reason = transform_refusal(metarig)
    assert reason is not None and "'metarig'" in reason and "(1.0, 2.0, 0.5)" in reason and "Apply" in reason
    metarig.scale = (1.0, 0.0, 1.0)
    bpy.context.view_layer.update()
    assert "zero" in transform_refusal(metarig)
    with pytest.raises(DataPoseError, match="zero"):
        skeleton_from_armature(metarig)


def test_use_deform_only(bpy):
    # root -> ctrl (non-deform) -> child; root -> leaf ; a non-deform leaf under child.
    arm = bpy.data.armatures.new("rig")
    ob = bpy.data.objects.new("rig", arm)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode='EDIT')
    eb = arm.edit_bones

    def bone(name, head, tail, parent=None, deform=True):
        b = eb.new(name)
        b.head, b.tail, b.parent, b.use_deform = head, tail, parent, deform
        return b

    root = bone("root", (0, 0, 1), (0, 0, 1.5))
    ctrl = bone("ctrl", (0, 0, 1.5), (0, 0.2, 1.7), root, deform=False)
    child = bone("child", (0, 0.2, 1.7), (0.3, 0.2, 1.9), ctrl)
    bone("widget", (0.3, 0.2, 1.9), (0.3, 0.2, 2.2), child, deform=False)
    bone("leaf", (0.1, 0, 1.0), (0.4, -0.1, 0.8), root)
    bpy.ops.object.mode_set(mode='OBJECT')

    full = skeleton_from_armature(ob)
    assert set(full.names) == {"root", "ctrl", "child", "widget", "widget_End", "leaf", "leaf_End"}

    sk = skeleton_from_armature(ob, use_deform_only=True)
    assert set(sk.names) == {"root", "child", "child_End", "leaf", "leaf_End"}
    assert sk.names[sk.parents[sk.index("child")]] == "root"
    assert sk.names[sk.parents[sk.index("child_End")]] == "child"
    got = rest_positions(sk)
    expected = blender_world_heads_tails(ob)
    expected["child_End"] = BLENDER_TO_CORE @ np.array(arm.bones["child"].tail_local)
    for name in sk.names:
        np.testing.assert_allclose(got[name], expected[name], atol=1e-6, err_msg=name)


def test_rejects_non_armature(bpy):
    ob = bpy.data.objects.new("empty", None)
    with pytest.raises(TypeError):
        skeleton_from_armature(ob)


# --- Armature imported from a CMU BVH ------------------------------------------------------------

@pytest.mark.parametrize("scale", [1.0, 0.056444])
def test_bvh_import_matches_bvh_offsets(bpy, shared_data, scale):
    """Blender's importer (-Z forward, Y up) bakes the Y-up -> Z-up rotation into the bones
    (object matrix stays identity), so in core Y-up space the rest joints are exactly
    ``global_scale *`` the BVH rest positions."""
    path = shared_data / BVH_115_02
    bvh = bvh_rest_positions(path)
    assert len(bvh) == 31 + 7
    ob = import_cmu(bpy, path, scale)
    np.testing.assert_allclose(np.array(ob.matrix_world), np.eye(4), atol=1e-7)

    sk = skeleton_from_armature(ob)
    got = rest_positions(sk)
    joints = [n for n in bvh if not n.endswith("_End")]
    assert set(joints) == {b.name for b in ob.data.bones}
    assert [n for n in sk.names if not n.endswith("_End")] == joints  # same depth-first order
    for name in joints:
        np.testing.assert_allclose(got[name], scale * bvh[name], atol=1e-5 * max(scale, 1.0), err_msg=name)
    # Leaf bones end at the BVH End Site (none is degenerate in this file).
    ends = [n for n in bvh if n.endswith("_End")]
    assert sorted(ends) == sorted(n for n in sk.names if n.endswith("_End"))
    for name in ends:
        np.testing.assert_allclose(got[name], scale * bvh[name], atol=1e-5, err_msg=name)
    # Parents as in the file.
    for b in ob.data.bones:
        p = sk.parents[sk.index(b.name)]
        assert (p == -1) if b.parent is None else sk.names[p] == b.parent.name


def test_bvh_import_follows_object_transform(bpy, shared_data):
    """An imported BVH scaled to metres, turned and moved: its skeleton is the file's, scaled, in the
    armature's own space (Blender's importer turns the file's Y up to Blender's Z, the core turns it
    back), and ``core_to_world`` places it where Blender shows it."""
    ob = import_cmu(bpy, shared_data / BVH_115_02)
    bvh = bvh_rest_positions(shared_data / BVH_115_02)
    s = 0.056444  # CMU units -> metres
    ob.scale = (s, s, s)
    ob.rotation_euler = (0.0, 0.0, math.radians(90))  # turn about Blender Z (= core Y)
    ob.location = (1.0, 2.0, 3.0)
    bpy.context.view_layer.update()
    sk = skeleton_from_armature(ob)
    got = rest_positions(sk)
    for name, p in bvh.items():
        np.testing.assert_allclose(got[name], s * p, atol=1e-5, err_msg=name)
    placed = world_of(ob, sk)
    for name, p in blender_world_heads_tails(ob).items():
        np.testing.assert_allclose(placed[name], p, atol=1e-6, err_msg=name)


# --- The extension as Blender installs it ------------------------------------------------------

@pytest.mark.slow
def test_built_extension_installs_and_imports(bpy, tmp_path):
    """Build the zip with Blender's extension CLI, install it into bpy and convert an armature
    through ``bl_ext.user_default.datapose`` (the relative ``..core`` import must resolve)."""
    import importlib

    import addon_utils

    cli = Path(bpy.utils.resource_path("LOCAL")) / "scripts/addons_core/bl_pkg/cli/blender_ext.py"
    assert cli.is_file(), cli
    out = subprocess.run([sys.executable, str(cli), "build", "--source-dir", str(REPO),
                          "--output-dir", str(tmp_path)], check=False, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    (zip_path,) = tmp_path.glob("datapose-*.zip")
    import zipfile

    names = set(zipfile.ZipFile(zip_path).namelist())
    assert {"blender_manifest.toml", "__init__.py", "blender_addon/__init__.py",
            "blender_addon/armature.py", "core/skeleton.py"} <= names
    assert not any(n.startswith((".venv/", "tests/", "scripts/", ".ci/", ".git")) or "__pycache__" in n
                   for n in names)

    res = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default",
                                                   enable_on_install=True)
    assert res == {"FINISHED"}
    module = "bl_ext.user_default.datapose"
    try:
        assert addon_utils.check(module) == (True, True)
        armature = importlib.import_module(module + ".blender_addon.armature")
        bpy.ops.object.armature_add()
        sk = armature.skeleton_from_armature(bpy.context.object)
        assert sk.names == ("Bone", "Bone_End")
        assert type(sk).__module__ == module + ".core.skeleton"
    finally:
        addon_utils.disable(module, default_set=True)
