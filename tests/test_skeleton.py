"""core.skeleton: Skeleton validation and batched forward kinematics, checked against a naive
4x4-matrix FK written here, against Blender's own BVH importer (bpy, no mocks) and against
hand-computed synthetic chains."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.bvh import read_bvh
from core.skeleton import Motion, Skeleton, forward_kinematics, identity_rotations

CMU = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
CC = "cmu_002_01_walk_ccbase_60fps.bvh"  # extra RL_BoneRoot root: 6 channels, about -90 deg X

# Blender world (Z up, -Y front) -> core world (Y up, +Z front): core = (x_b, z_b, -y_b).
B2C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@pytest.fixture(scope="module")
def clips(shared_data):
    return {name: read_bvh(shared_data / name) for name in (CMU, CC)}


# --- an independent FK: per frame, per joint, 4x4 homogeneous matrices ----------------------------

def _rx(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_AXIS_ROT = {"x": _rx, "y": _ry, "z": _rz}


def naive_fk(clip, row: int) -> list[np.ndarray]:
    """World 4x4 matrix of every joint for one frame row, straight from the channel values:
    local = T(offset + position channels) @ (R_c1 @ R_c2 @ R_c3 in channel order)."""
    sk = clip.skeleton
    values = clip.values[row]
    col = 0
    world: list[np.ndarray] = []
    for j, chans in enumerate(clip.channels):
        t = np.array(sk.offsets[j], dtype=float)
        r = np.eye(3)
        for name in chans:
            v = float(values[col])
            col += 1
            axis, kind = name[0].lower(), name[1:].lower()
            if kind == "position":
                t["xyz".index(axis)] += v
            else:
                assert kind == "rotation", name
                r = r @ _AXIS_ROT[axis](v)
        local = np.eye(4)
        local[:3, :3] = r
        local[:3, 3] = t
        p = sk.parents[j]
        world.append(local if p < 0 else world[p] @ local)
    assert col == clip.values.shape[1]
    return world


def _sample_rows(n: int) -> list[int]:
    rng = np.random.default_rng(1234)
    return sorted({0, 1, n // 2, n - 1, *rng.integers(0, n, 3).tolist()})


@pytest.mark.parametrize("name", [CMU, CC])
def test_fk_matches_naive_matrix_recursion(clips, name):
    clip = clips[name]
    world_r, world_p = clip.to_motion().world()
    rows = _sample_rows(len(clip.values))
    scale = np.abs(world_p[rows]).max()
    worst = 0.0
    for row in rows:
        m = np.array(naive_fk(clip, row))
        np.testing.assert_allclose(world_p[row], m[:, :3, 3], rtol=0, atol=1e-9 * scale, err_msg=f"row {row}")
        np.testing.assert_allclose(world_r[row], m[:, :3, :3], rtol=0, atol=1e-12, err_msg=f"row {row}")
        worst = max(worst, np.abs(world_p[row] - m[:, :3, 3]).max())
    print(f"\n{name}: max |FK - naive| = {worst:.3g} (scale {scale:.4g}, rows {rows})")


def test_cc_root_turns_the_z_up_file_to_y_up(clips):
    """The CC file is Z up; its RL_BoneRoot (offset 0, about -90 deg X) stands the body up in Y."""
    clip = clips[CC]
    sk = clip.skeleton
    assert sk.names[:2] == ("RL_BoneRoot", "CC_Base_Hip") and sk.parents[1] == 0
    np.testing.assert_allclose(sk.offsets[0], 0.0)
    assert sk.offsets[1, 2] > 100 and abs(sk.offsets[1, :2]).max() < 1e-6
    _, world_p = clip.to_motion().world()
    hip = world_p[:, 1] - world_p[:, 0]
    np.testing.assert_allclose(hip[:, 1], sk.offsets[1, 2], rtol=1e-3)  # hip 105 up in +Y
    assert np.abs(hip[:, [0, 2]]).max() < 1e-3 * sk.offsets[1, 2]


# --- against Blender's BVH importer -----------------------------------------------------------------

def import_bvh(bpy, path, **kw):
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=1.0, rotate_mode='NATIVE',
                            axis_forward='-Z', axis_up='Y', **kw)
    ob = bpy.context.object
    assert ob is not None and ob.type == 'ARMATURE'
    return ob


def blender_heads_tails(bpy, ob, frame: int) -> tuple[dict, dict]:
    """Posed world heads and tails of every pose bone at ``frame``, in core Y-up space."""
    bpy.context.scene.frame_set(frame)
    m = np.array(ob.matrix_world)
    heads, tails = {}, {}
    for pb in ob.pose.bones:
        heads[pb.name] = B2C @ (m[:3, :3] @ np.array(pb.head) + m[:3, 3])
        tails[pb.name] = B2C @ (m[:3, :3] @ np.array(pb.tail) + m[:3, 3])
    return heads, tails


def _max_err(heads: dict, sk: Skeleton, pos: np.ndarray) -> float:
    return max(np.abs(heads[n] - pos[sk.index(n)]).max() for n in heads)


@pytest.mark.parametrize("name", [CMU, CC])
def test_fk_matches_blender_importer(bpy, shared_data, clips, name):
    clip = clips[name]
    sk = clip.skeleton
    _, world_p = clip.to_motion().world()
    n = len(clip.values)
    ob = import_bvh(bpy, shared_data / name)
    # The importer bakes the axis conversion into the bones; the object stays at identity.
    np.testing.assert_allclose(np.array(ob.matrix_world), np.eye(4), atol=1e-6)
    # Blender's importer takes position channels as the joint's position in its parent's frame
    # (replacing the OFFSET: pose location = value - OFFSET); core adds them to the OFFSET. The two
    # agree only where joints with position channels have a zero OFFSET, as in these files.
    for j, chans in enumerate(clip.channels):
        if any(c.lower().endswith("position") for c in chans):
            np.testing.assert_array_equal(sk.offsets[j], 0.0, err_msg=sk.names[j])
    joints = [sk.names[j] for j in range(len(sk)) if not sk.end_site[j]]
    assert sorted(pb.name for pb in ob.pose.bones) == sorted(joints)

    # Default frame_start=1 and use_fps_scale=False: BVH row r is keyed at Blender frame r + 1
    # (the importer's internal frame 0 is its rest pose and is skipped).
    action = ob.animation_data.action
    assert tuple(action.frame_range) == (1.0, float(n))

    rows = sorted({0, 1, n // 3, 2 * n // 3, n - 1})
    size = np.abs(world_p[rows]).max()
    tol = 1e-4 * size
    worst_head = worst_tail = 0.0
    # End Sites: the importer makes a leaf bone's tail its End Site unless that offset is shorter
    # than 0.001 * global_scale; such zero-length bones get a made-up tail (the parent's direction
    # or the average bone length along +Y), so they are not compared (all 41 CC End Sites are
    # zero-length; all 7 CMU ones are real).
    ends = [e for e in np.flatnonzero(sk.end_site) if np.linalg.norm(sk.offsets[e]) > 1e-3]
    assert len(ends) == (7 if name == CMU else 0)
    for row in rows:
        heads, tails = blender_heads_tails(bpy, ob, row + 1)
        for joint in joints:
            np.testing.assert_allclose(heads[joint], world_p[row, sk.index(joint)], rtol=0, atol=tol,
                                       err_msg=f"{joint} at row {row}")
        worst_head = max(worst_head, _max_err(heads, sk, world_p[row]))
        for e in ends:
            leaf = sk.names[sk.parents[e]]
            np.testing.assert_allclose(tails[leaf], world_p[row, e], rtol=0, atol=tol,
                                       err_msg=f"tail of {leaf} vs {sk.names[e]} at row {row}")
            worst_tail = max(worst_tail, np.abs(tails[leaf] - world_p[row, e]).max())
        # The frame mapping is pinned: the neighbouring row is clearly a different pose.
        other = row + 1 if row + 1 < n else row - 1
        assert _max_err(heads, sk, world_p[other]) > 10 * tol
    print(f"\n{name}: max |Blender head - FK| = {worst_head:.3g}, max |tail - End Site| = {worst_tail:.3g}"
          f" (size {size:.4g}, tol {tol:.3g}, rows {rows})")


def test_blender_frame_start_shifts_rows(bpy, shared_data, clips):
    """``frame_start=k`` keys BVH row r at frame k + r; values below 1 are clamped to 1."""
    clip = clips[CMU]
    sk = clip.skeleton
    _, world_p = clip.to_motion().world()
    n = len(clip.values)
    tol = 1e-4 * np.abs(world_p).max()
    ob = import_bvh(bpy, shared_data / CMU, frame_start=7)
    assert tuple(ob.animation_data.action.frame_range) == (7.0, 7.0 + n - 1)
    for row in (0, 5, n - 1):
        heads, _ = blender_heads_tails(bpy, ob, 7 + row)
        assert _max_err(heads, sk, world_p[row]) < tol, row

    bpy.ops.wm.read_factory_settings(use_empty=True)
    ob = import_bvh(bpy, shared_data / CMU, frame_start=-3)
    assert tuple(ob.animation_data.action.frame_range) == (1.0, float(n))


# --- batched FK, translations, rest rotations (synthetic) -------------------------------------------

def _random_rotations(rng, shape) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def test_batched_equals_frame_by_frame_on_a_real_clip(clips):
    motion = clips[CC].to_motion()
    rows = np.arange(0, len(motion), 17)
    rot, trans = motion.rotations[rows], motion.translations[rows]
    world_r, world_p = forward_kinematics(motion.skeleton, rot, trans)
    assert world_r.shape == (len(rows), len(motion.skeleton), 3, 3)
    for k in range(len(rows)):
        r1, p1 = forward_kinematics(motion.skeleton, rot[k:k + 1], trans[k:k + 1])
        np.testing.assert_allclose(world_r[k], r1[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(world_p[k], p1[0], rtol=0, atol=1e-10)


def test_batched_equals_frame_by_frame_with_rest_rotations_and_two_roots():
    rng = np.random.default_rng(7)
    #        0       1  2  3  4   5 (second root) 6
    parents = [-1, 0, 1, 1, 0, -1, 5]
    sk = Skeleton(tuple("abcdefg"), parents, rng.normal(size=(7, 3)),
                  rest_rotations=_random_rotations(rng, (7,)))
    rot = _random_rotations(rng, (5, 7))
    trans = rng.normal(size=(5, 7, 3))
    world_r, world_p = forward_kinematics(sk, rot, trans)
    for k in range(5):
        r1, p1 = forward_kinematics(sk, rot[k:k + 1], trans[k:k + 1])
        np.testing.assert_allclose(world_r[k], r1[0], atol=1e-12)
        np.testing.assert_allclose(world_p[k], p1[0], atol=1e-12)
    # None translations == zero translations.
    r0, p0 = forward_kinematics(sk, rot)
    r0z, p0z = forward_kinematics(sk, rot, np.zeros((5, 7, 3)))
    np.testing.assert_array_equal(p0, p0z)
    np.testing.assert_array_equal(r0, r0z)


def test_translation_on_a_non_root_joint_shifts_its_subtree():
    # root -> a -> b -> c ; root -> d
    names = ("root", "a", "b", "c", "d")
    parents = [-1, 0, 1, 2, 0]
    offsets = [[1.0, 2.0, 3.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]
    sk = Skeleton(names, parents, offsets)
    rng = np.random.default_rng(3)
    rot = _random_rotations(rng, (2, 5))
    base = np.zeros((2, 5, 3))
    moved = base.copy()
    t = np.array([0.3, -0.5, 2.0])
    moved[:, 1] = t  # on "a", in the root's frame
    r0, p0 = forward_kinematics(sk, rot, base)
    r1, p1 = forward_kinematics(sk, rot, moved)
    np.testing.assert_allclose(r1, r0, atol=1e-12)  # translations never rotate anything
    shift = np.einsum("nab,b->na", r0[:, 0], t)  # t expressed in the parent's (root's) world frame
    for j in (1, 2, 3):
        np.testing.assert_allclose(p1[:, j], p0[:, j] + shift, atol=1e-12, err_msg=names[j])
    for j in (0, 4):
        np.testing.assert_allclose(p1[:, j], p0[:, j], atol=1e-12, err_msg=names[j])
    # Hand-computed with identity rotations: a at root + (0, 1, 0) + t.
    _, p = forward_kinematics(sk, identity_rotations(1, 5), moved[:1])
    np.testing.assert_allclose(p[0, 1], [1.3, 2.5, 5.0], atol=1e-12)
    np.testing.assert_allclose(p[0, 3], [2.3, 3.5, 5.0], atol=1e-12)
    # A translation on the root is a world translation of everything.
    rootmoved = base.copy()
    rootmoved[:, 0] = t
    _, p2 = forward_kinematics(sk, rot, rootmoved)
    np.testing.assert_allclose(p2, p0 + t, atol=1e-12)


# Exact 90-degree rotations (integer matrices), so the expected positions are exact.
RX90 = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=float)
RY90 = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=float)
RZ90 = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)


def test_rest_rotation_is_applied_before_the_pose_rotation():
    """local = rest @ pose on a 3-joint chain, against positions worked out by hand:

    j0 at (1, 2, 3): W0 = Rz90 @ Rx90.  W0 (1, 0, 0) = Rz90 (1, 0, 0) = (0, 1, 0) -> j1 = (1, 3, 3).
    W1 = W0 @ Ry90 @ Rz90.  Rz90 (0, 1, 0) = (-1, 0, 0); Ry90 -> (0, 0, 1); Rx90 -> (0, -1, 0);
    Rz90 -> (1, 0, 0) -> j2 = (2, 3, 3).
    """
    sk = Skeleton(("j0", "j1", "j2"), [-1, 0, 1], [[1, 2, 3], [1, 0, 0], [0, 1, 0]],
                  rest_rotations=[RZ90, RY90, np.eye(3)])
    pose = np.array([[RX90, RZ90, np.eye(3)]])
    world_r, world_p = forward_kinematics(sk, pose)
    np.testing.assert_allclose(world_p[0], [[1, 2, 3], [1, 3, 3], [2, 3, 3]], atol=1e-12)
    np.testing.assert_allclose(world_r[0, 0], RZ90 @ RX90, atol=1e-12)
    np.testing.assert_allclose(world_r[0, 1], RZ90 @ RX90 @ RY90 @ RZ90, atol=1e-12)
    np.testing.assert_allclose(world_r[0, 2], world_r[0, 1], atol=1e-12)
    # The other order (pose @ rest) would put j1 at (1, 2, 4) and j2 elsewhere: the test discriminates.
    wrong = (RX90 @ RZ90) @ [1, 0, 0]
    assert not np.allclose(world_p[0, 1], [1, 2, 3] + wrong)

    # Rest pose (identity pose rotations): only the rest rotations act.
    # Rz90 (1, 0, 0) = (0, 1, 0) -> j1 = (1, 3, 3); Rz90 Ry90 (0, 1, 0) = Rz90 (0, 1, 0) = (-1, 0, 0)
    # -> j2 = (0, 3, 3).
    rest_r, rest_p = sk.rest_pose()
    np.testing.assert_allclose(rest_p, [[1, 2, 3], [1, 3, 3], [0, 3, 3]], atol=1e-12)
    np.testing.assert_allclose(rest_r[1], RZ90 @ RY90, atol=1e-12)

    # Pose translations are in the parent's frame, added to the offset before the parent's rotation.
    trans = np.zeros((1, 3, 3))
    trans[0, 2] = [0, 1, 0]  # doubles j2's offset
    _, p = forward_kinematics(sk, pose, trans)
    np.testing.assert_allclose(p[0, 2], [3, 3, 3], atol=1e-12)


def test_motion_world_is_forward_kinematics():
    sk = Skeleton(("j0", "j1", "j2"), [-1, 0, 1], [[1, 2, 3], [1, 0, 0], [0, 1, 0]],
                  rest_rotations=[RZ90, RY90, np.eye(3)])
    rng = np.random.default_rng(11)
    rot, trans = _random_rotations(rng, (4, 3)), rng.normal(size=(4, 3, 3))
    motion = Motion(sk, rot, trans, 1 / 30)
    assert len(motion) == 4
    for got, want in zip(motion.world(), forward_kinematics(sk, rot, trans)):
        np.testing.assert_array_equal(got, want)


# --- Skeleton validation and tree queries ---------------------------------------------------------

def test_duplicate_names_raise_naming_them():
    with pytest.raises(ValueError, match=r"duplicate joint names: hip, knee"):
        Skeleton(("hip", "knee", "hip", "knee", "foot"), [-1, 0, 1, 2, 3], np.zeros((5, 3)))


@pytest.mark.parametrize("parents", [[1, -1, 0], [-1, 2, 0], [-1, 1, 0], [-1, 0]])
def test_parents_not_topological_raise(parents):
    # child before parent, parent after child, self-parent, wrong length
    with pytest.raises(ValueError, match=r"parent index < child index"):
        Skeleton(("a", "b", "c"), parents, np.zeros((3, 3)))


def test_index_of_missing_joint_raises_key_error_naming_it():
    sk = Skeleton(("Hips", "Spine"), [-1, 0], np.zeros((2, 3)))
    assert sk.index("Spine") == 1
    with pytest.raises(KeyError, match=r"'LeftFoot'"):
        sk.index("LeftFoot")


def test_tree_queries_on_a_small_tree():
    #  0 root ── 1 spine ── 2 neck ── 3 head
    #        │           └─ 4 arm
    #        └─ 5 leg
    sk = Skeleton(("root", "spine", "neck", "head", "arm", "leg"), [-1, 0, 1, 2, 1, 0], np.ones((6, 3)))
    assert len(sk) == 6
    assert sk.children(0) == [1, 5] and sk.children(1) == [2, 4] and sk.children(3) == []
    assert sk.ancestors(3) == [2, 1, 0]
    assert sk.ancestors(4) == [1, 0]
    assert sk.ancestors(0) == []
    assert sk.path(0, 3) == [1, 2]
    assert sk.path(1, 3) == [2]
    assert sk.path(2, 3) == []
    assert sk.path(0, 4) == [1]
    assert sk.is_ancestor(0, 3) and sk.is_ancestor(1, 4)
    assert not sk.is_ancestor(3, 3) and not sk.is_ancestor(5, 3) and not sk.is_ancestor(3, 0)
    with pytest.raises(ValueError, match="leg is not an ancestor of head"):
        sk.path(5, 3)
    with pytest.raises(ValueError, match="head is not an ancestor of head"):
        sk.path(3, 3)


def test_defaults_and_normalisation():
    sk = Skeleton(["a", "b"], [-1, 0], [0, 0, 0, 1, 2, 3])
    assert sk.names == ("a", "b")
    assert sk.parents.dtype.kind == "i"
    np.testing.assert_array_equal(sk.offsets, [[0, 0, 0], [1, 2, 3]])
    np.testing.assert_array_equal(sk.rest_rotations, np.tile(np.eye(3), (2, 1, 1)))
    np.testing.assert_array_equal(sk.end_site, [False, False])
