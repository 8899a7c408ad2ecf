"""The body model on real rigs: DOF table, angle conventions, batched FK."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.bvh import read_bvh
from core.mapping import resolve_mapping
from core.model import ROLE_ORDER, BodyModel, Hinge, RigLimit, role_spec
from core.rotations import angle_between, euler_angles, from_rotvec, normalize

from . import dev_problem

CMU_02 = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
CC_WALK = "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh"


def load(shared_data, name):
    clip = read_bvh(shared_data / name)
    return clip, BodyModel(clip.skeleton, resolve_mapping(clip.skeleton))


@pytest.fixture(scope="module")
def cmu(shared_data):
    return load(shared_data, CMU_02)


def test_dof_table_is_the_documented_one(cmu):
    _, model = cmu
    assert model.roles == ROLE_ORDER  # CMU maps every role
    assert model.dof == 49 and model.describe()["joint_angles"] == 43
    kinds = {r: model.spec[r].kind for r in model.roles}
    assert kinds["left_forearm"] == kinds["right_shin"] == "hinge"
    assert [len(model.spec[r].dof_names) for r in ("spine", "neck", "head", "left_shoulder", "left_hand",
                                                    "left_thigh", "left_foot", "left_toe")] == [3, 2, 3, 2, 2, 3, 2, 2]
    parts = model.describe()["parts"]
    assert set(parts) == {"left_arm", "right_arm", "torso", "left_leg", "right_leg"}
    assert parts["left_arm"]["axis"] == ["left_upper_arm", "left_hand"]
    assert parts["left_leg"]["dof"] == 8 and parts["left_arm"]["dof"] == 8


def test_right_side_mirrors_the_left():
    for base in ("upper_arm", "forearm", "thigh", "foot"):
        left, right = role_spec(f"left_{base}"), role_spec(f"right_{base}")
        np.testing.assert_allclose(right.direction, left.direction * [-1, 1, 1])
        np.testing.assert_allclose(right.dof_axes, left.dof_axes * [1, -1, -1])
        np.testing.assert_array_equal(right.lower, left.lower)


@pytest.mark.parametrize("role", ["spine", "neck", "left_shoulder", "left_upper_arm", "right_forearm",
                                  "left_hand", "right_thigh", "left_shin", "right_foot", "left_toe"])
def test_compose_then_decompose_is_identity_within_limits(cmu, role):
    _, model = cmu
    sp = model.spec[role]
    assert sp.dof_axes.shape == model.dof_axes[role].shape
    rng = np.random.default_rng(7)
    values = rng.uniform(sp.lower * 0.9, sp.upper * 0.9, size=(400, len(sp.dof_names)))
    swing = np.abs(sp.dof_axes @ sp.direction) < 0.5
    values = values[np.linalg.norm(values[:, swing], axis=1) < 0.95 * np.pi]  # a swing beyond 180° is another swing
    np.testing.assert_allclose(model.decompose(role, model.compose(role, values)), values, atol=1e-9)


def test_decompose_clamps_to_limits(cmu):
    _, model = cmu
    sp = model.spec["left_shin"]
    too_far = np.radians([[170.0], [-40.0]])
    np.testing.assert_allclose(model.decompose("left_shin", model.compose("left_shin", too_far)),
                               [[sp.upper[0]], [sp.lower[0]]])


def test_rest_pose_round_trips_through_the_model(cmu):
    _, model = cmu
    rot, pos = model.skeleton.rest_pose()
    q = model.from_pose(rot[None], pos[None])
    _, pos2 = model.forward(q)
    np.testing.assert_allclose(pos2[0], pos, atol=1e-9)
    # the neutral is geometric, not the zero pose: CMU's rest torso reads as the bends its rest joints
    # have, its lower-back-to-neck link 10.7° forward of the body's up (hip centre to neck)
    np.testing.assert_allclose(np.degrees(q[0, model.slices["spine"]][0]), 10.7, atol=0.1)
    for r in ("chest", "neck", "head"):
        assert np.degrees(np.abs(q[0, model.slices[r]])).max() < 5, r
    # CMU rest is a T-pose: the upper arms point sideways, i.e. close to the canonical pose
    assert np.degrees(np.abs(q[0, model.slices["left_upper_arm"]][:2])).max() < 25


def test_cc_zero_pose_is_read_as_the_posture_it_is(shared_data):
    """CC base's zero pose (legs and arms up) is exact in the model and reads as legs raised, torso upright."""
    _, model = load(shared_data, CC_WALK)
    rot, pos = model.skeleton.rest_pose()
    q = model.from_pose(rot[None], pos[None], clamp=False)
    np.testing.assert_allclose(model.forward(q)[1][0], pos, atol=1e-9 * model.leg_length)
    for r in ("spine", "chest", "neck", "head"):
        assert np.degrees(np.abs(q[0, model.slices[r]])).max() < 5, r
    for side in ("left", "right"):
        assert abs(np.degrees(q[0, model.slices[f"{side}_thigh"]][0])) > 170  # the thigh points up: flexed ~180°


@pytest.mark.parametrize("name", [CMU_02, CC_WALK])
def test_angle_zero_is_the_canonical_direction_relative_to_the_parent(shared_data, name):
    """The neutral is geometric: with every angle 0, each link points in its canonical direction in the
    pelvis's frame, whatever the rig's zero pose (CC base: legs and arms up)."""
    _, model = load(shared_data, name)
    q = np.zeros((1, model.dof))
    q[0, :3] = model.rest_world_pos[model.joint["pelvis"]]
    rot, pos = model.forward(q)
    dirs = model.link_directions(rot, pos)
    pelvis = model.frames(q)["pelvis"][0]
    for r, d in dirs.items():
        if r == "pelvis":
            continue  # the pelvis link (hip centre to lower back) is rig-specific
        angle = np.degrees(angle_between(pelvis @ model.spec[r].direction, d[0]))
        # a hinge keeps its rest link's small offset from the hinge plane (CC base's elbows: 0.23°)
        assert angle < (0.5 if model.spec[r].kind == "hinge" else 1e-6), (r, angle)
    axis = model.torso_axis(pos)[0]
    assert np.degrees(angle_between(pelvis @ np.array([0.0, 1.0, 0.0]), axis)) < 5  # near-straight torso


def test_angles_mean_the_same_on_both_sides_and_are_anatomical(cmu):
    """Over a real clip: knees and elbows flex positively and the left/right legs agree roughly."""
    clip, model = cmu
    rot, pos = clip.to_motion().world()
    q = model.from_pose(rot, pos, clamp=False)
    for side in ("left", "right"):
        knee = np.degrees(q[:, model.slices[f"{side}_shin"]][:, 0])
        elbow = np.degrees(q[:, model.slices[f"{side}_forearm"]][:, 0])
        assert knee.min() > -10 and knee.max() > 20
        assert elbow.min() > -10 and elbow.max() > 20
    # picking up the box: the whole body bends forward (pelvis tilt + spine flex) around the lowest reach
    lowest = int(np.argmin(pos[:, model.joint["left_hand"], 1]))
    bend = q[lowest, model.slices["pelvis"]][0] + q[lowest, model.slices["spine"]][0]
    assert np.degrees(bend) > 30
    left, right = (np.degrees(q[:, model.slices[f"{s}_thigh"]][:, 0]) for s in ("left", "right"))
    assert np.corrcoef(left, right)[0, 1] > 0.8  # both hips flex together in this symmetric lift


def test_hinge_angle_equals_the_geometric_bend(cmu):
    """Elbow/knee DOF = angle between the two links (the rest pose has them straight)."""
    clip, model = cmu
    rot, pos = clip.to_motion().world()
    q = model.from_pose(rot, pos, clamp=False)
    dirs = model.link_directions(*model.forward(q))
    for upper, lower in (("left_upper_arm", "left_forearm"), ("right_thigh", "right_shin")):
        bend = np.degrees(angle_between(dirs[upper], dirs[lower]))
        dof = np.abs(np.degrees(q[:, model.slices[lower]][:, 0]))
        np.testing.assert_allclose(dof, bend, atol=0.5)


def test_a_rigs_own_hinge_turns_the_bone_about_its_axis_only(cmu):
    """A declared hinge (a rig whose elbow may turn about one local axis only, 12° off the limb-plane
    normal the model would take, as on Rigify's metarig) makes the forearm's pose rotation a rotation
    about that axis, by the hinge angle's change from rest; the rest pose still round-trips; the rig's
    range narrows the limits."""
    clip, plain = cmu
    sk = clip.skeleton
    j, up = plain.joint["left_forearm"], plain.joint["left_upper_arm"]
    normal = plain.rest_world_rot[up] @ plain.A["left_upper_arm"] @ plain.dof_axes["left_forearm"][0]
    link = normalize(plain.rest_world_pos[plain.joint["left_hand"]] - plain.rest_world_pos[j])
    axis = from_rotvec(link * np.radians(12.0)) @ normal
    model = BodyModel(sk, resolve_mapping(sk), hinges={"left_forearm": Hinge(tuple(axis), -0.2, 1.5)})
    rot, pos = sk.rest_pose()
    q0 = model.from_pose(rot[None], pos[None], clamp=False)
    np.testing.assert_allclose(model.forward(q0)[1][0], pos, atol=1e-9)
    rest_angle = q0[0, model.slices["left_forearm"]][0]
    q = np.repeat(q0, 3, axis=0)
    q[:, model.slices["left_forearm"]] = rest_angle + np.array([[0.3], [1.0], [-0.15]])
    local = model.to_pose(q)[0][:, j]
    local_axis = rot[j].T @ axis  # the declared axis in the forearm's own rest frame
    np.testing.assert_allclose(Rotation.from_matrix(local).as_rotvec(), np.array([0.3, 1.0, -0.15])[:, None] * local_axis, atol=1e-9)
    sl = model.slices["left_forearm"]
    np.testing.assert_allclose([model.lower[sl][0], model.upper[sl][0]],
                               [max(rest_angle - 0.2, np.radians(-10)), min(rest_angle + 1.5, np.radians(160))])
    assert model.dof_axes["left_forearm"][0] @ plain.dof_axes["left_forearm"][0] > 0.95  # still the flexion axis
    # the same hinge declared about the opposite axis: flexion turns the other way about it
    flipped = BodyModel(sk, resolve_mapping(sk), hinges={"left_forearm": Hinge(tuple(-axis), -0.2, 1.5)})
    np.testing.assert_allclose(flipped.dof_axes["left_forearm"], model.dof_axes["left_forearm"], atol=1e-12)
    np.testing.assert_allclose([flipped.lower[sl][0], flipped.upper[sl][0]],
                               [max(rest_angle - 1.5, np.radians(-10)), rest_angle + 0.2])
    with pytest.raises(ValueError, match="left_forearm .*more than 60°"):
        BodyModel(sk, resolve_mapping(sk), hinges={"left_forearm": Hinge(tuple(link))})
    with pytest.raises(ValueError, match="left_thigh: only mapped forearms and shins"):
        BodyModel(sk, resolve_mapping(sk), hinges={"left_thigh": Hinge((1.0, 0.0, 0.0))})


def test_batched_fk_equals_frame_by_frame(shared_data):
    clip, model = load(shared_data, CC_WALK)
    rot, pos = clip.to_motion().world()
    q = model.from_pose(rot[::20], pos[::20])
    batch = model.forward(q)[1]
    single = np.concatenate([model.forward(q[i:i + 1])[1] for i in range(len(q))])
    np.testing.assert_allclose(batch, single, atol=1e-9)
    # unmapped joints keep their rest pose: a finger's offset from the hand is rigid in the hand's frame
    sk = model.skeleton
    hand, finger = model.joint["left_hand"], sk.index("CC_Base_L_Mid1")
    world_rot = model.forward(q)[0]
    local = np.einsum("nba,nb->na", world_rot[:, hand], batch[:, finger] - batch[:, hand])
    np.testing.assert_allclose(local, np.broadcast_to(sk.offsets[finger], local.shape), atol=1e-6)


def test_link_direction_of_terminal_roles_is_rigid(cmu):
    clip, model = cmu
    rot, pos = clip.to_motion().world()
    dirs = model.link_directions(rot, pos)
    head = normalize(pos[:, model.link["head"][1]].mean(1) - pos[:, model.joint["head"]])
    assert np.degrees(angle_between(dirs["head"], head)).max() < 1e-6  # CMU head end site moves rigidly


def test_turning_a_pose_about_the_vertical_changes_its_pelvis_yaw_only(cmu):
    """The pelvis is yaw @ tilt: a pose turned about the vertical keeps its tilts (so rewards on
    pelvis displacements, and the search, do not depend on where the character faces)."""
    _, model = cmu
    rng = np.random.default_rng(4)
    values = rng.uniform(-0.8, 0.8, (50, 3))
    q = model.compose("pelvis", values)
    for angle in (0.3, np.pi / 2, -2.5):
        c, s = np.cos(angle), np.sin(angle)
        turn = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        turned = model.decompose("pelvis", turn @ q)
        np.testing.assert_allclose(turned[:, [0, 2]], values[:, [0, 2]], atol=1e-9)
        np.testing.assert_allclose(np.cos(turned[:, 1] - values[:, 1] - angle), 1.0, atol=1e-12)


def test_compose_all_equals_compose_per_role(cmu):
    _, model = cmu
    rng = np.random.default_rng(5)
    q = rng.uniform(-1.0, 1.0, (7, model.dof))
    every = model.compose_all(q)
    for r in model.roles:
        np.testing.assert_allclose(every[r], model.compose(r, q[:, model.slices[r]]), atol=1e-12)


@pytest.mark.parametrize("name", [CMU_02, CC_WALK])
def test_fk_of_the_used_joints_equals_the_full_fk(shared_data, name):
    """``forward(full=False)`` poses the joints the model reads exactly as the full FK does; the rest
    (fingers, face, end sites no link ends on) are NaN, so a reader of one fails loudly."""
    _, model = load(shared_data, name)
    rng = np.random.default_rng(2)
    q = np.clip(rng.normal(0.0, 0.5, (9, model.dof)), model.lower, model.upper)
    q[:, :3] = model.rest_world_pos[model.joint["pelvis"]] + rng.normal(0.0, 5.0, (9, 3))
    (rot, pos), (sub_rot, sub_pos) = model.forward(q), model.forward(q, full=False)
    used = model._used_joints
    np.testing.assert_array_equal(sub_rot[:, used], rot[:, used])
    np.testing.assert_array_equal(sub_pos[:, used], pos[:, used])
    unused = np.setdiff1d(np.arange(len(model.skeleton)), used)
    assert np.isnan(sub_pos[:, unused]).all() and np.isnan(sub_rot[:, unused]).all()
    assert set(model.joint.values()) <= set(used.tolist())
    for j in used:  # closed under parents
        assert model.skeleton.parents[j] < 0 or model.skeleton.parents[j] in used
    dirs, sub_dirs = model.link_directions(rot, pos), model.link_directions(sub_rot, sub_pos)
    for r in dirs:
        np.testing.assert_array_equal(sub_dirs[r], dirs[r])


def test_a_hand_with_nothing_below_it_is_refused_for_what_it_lacks(cmu):
    """A hand without fingers or End Site was blamed on 'the joints below sit on it'."""
    from core.skeleton import Skeleton

    clip, model = cmu
    sk = clip.skeleton
    hand = sk.index(sk.names[model.joint["left_hand"]])
    keep = [j for j in range(len(sk)) if hand not in sk.ancestors(j)]
    index = {j: i for i, j in enumerate(keep)}
    leafless = Skeleton([sk.names[j] for j in keep], [index.get(int(sk.parents[j]), -1) for j in keep],
                        sk.offsets[keep], end_site=sk.end_site[keep])
    mapping = {r: sk.names[j] for r, j in model.joint.items()}
    with pytest.raises(ValueError, match="left_hand 'LeftHand': no link in the rest pose: no child joint or End Site"):
        BodyModel(leafless, mapping, translation_joint=sk.names[model.translation_joint])


def test_a_role_under_another_posed_role_than_its_model_parent_is_posed_alike(cmu):
    """3ds Max Biped hangs the clavicles under the neck, not the chest: the same DOF must pose the same
    body. The clavicles were turned with the neck (arms 25° off in a retarget, a grader's finding)."""
    from core.skeleton import Skeleton

    clip, model = cmu
    sk = clip.skeleton
    neck = model.joint["neck"]
    rest_pos = model.rest_world_pos
    parents, offsets = sk.parents.copy(), sk.offsets.copy()
    for side in ("left", "right"):
        j = model.joint[f"{side}_shoulder"]
        assert neck < j and sk.parents[j] != neck and np.allclose(sk.rest_rotations, np.eye(3))
        parents[j], offsets[j] = neck, rest_pos[j] - rest_pos[neck]
    biped = BodyModel(Skeleton(sk.names, parents, offsets, sk.rest_rotations, sk.end_site),
                      resolve_mapping(Skeleton(sk.names, parents, offsets, sk.rest_rotations, sk.end_site)))
    rng = np.random.default_rng(0)
    q = np.clip(rng.normal(0.0, 0.4, (20, model.dof)), model.lower, model.upper)
    for full in (True, False):
        rot_a, pos_a = model.forward(q, full=full)
        rot_b, pos_b = biped.forward(q, full=full)
        np.testing.assert_allclose(pos_b, pos_a, atol=1e-9 * model.leg_length)
        np.testing.assert_allclose(rot_b, rot_a, atol=1e-9)
    assert [biped.skeleton.names[j] for j, *_ in biped._crossed] == [sk.names[model.joint[f"{s}_shoulder"]]
                                                                    for s in ("left", "right")]


def test_limit_slack_reads_the_joints_euler_angles_within_their_ranges(cmu):
    """A rig's own limit (``RigLimit``) is read on the joint's pose rotation as Blender's Euler angles:
    upper - angle and angle - lower per limited axis, the angle taken within 180° of its range's middle
    (a range across 180° holds -175° as 185°); a free axis gives nothing."""
    clip, free = cmu
    skeleton, mapping = clip.skeleton, resolve_mapping(clip.skeleton)
    j = free.joint["left_upper_arm"]
    limits = {"left_upper_arm": RigLimit("XYZ", (np.radians(170), -0.2, -np.inf), (np.radians(190), 0.3, np.inf))}
    model = BodyModel(skeleton, mapping, limits=limits)
    rot = model.rest_world_rot[None].copy()
    local = Rotation.from_euler("xyz", [np.radians(-175), 0.1, 0.0]).as_matrix()  # X -175°, then Y 0.1 rad
    rot[0, j] = rot[0, skeleton.parents[j]] @ skeleton.rest_rotations[j] @ local
    np.testing.assert_allclose(model.limit_slack(rot)[0], [np.radians(5), np.radians(15), 0.2, 0.3], atol=1e-9)
    assert free.limit_slack(rot).shape == (1, 0)
    with pytest.raises(ValueError, match="unmapped roles: tail"):
        BodyModel(skeleton, mapping, limits={"tail": limits["left_upper_arm"]})


def test_into_limits_turns_limited_joints_into_their_ranges_as_the_rig_would(shared_data):
    """``BodyModel.into_limits`` clips a limited role's Euler angles into its ranges (what the rig's Limit
    Rotation does to the pose) and reads the result back as the role's DOF: a ball joint (the upper arm)
    ends inside, the angles already inside stay; a rig that limits nothing gets its poses back as
    they are."""
    problem = dev_problem.load(shared_data)
    free = problem.char
    q = free.from_pose(problem.truth_rot[::10], problem.truth_pos[::10])
    sk = free.skeleton
    mapping = {r: sk.names[j] for r, j in free.joint.items()}
    limit = RigLimit("XYZ", (-0.6, -0.4, -np.inf), (0.6, 0.4, np.inf))
    model = BodyModel(sk, mapping, limits={"left_upper_arm": limit})
    before = model.limit_slack(model.forward(q, full=False)[0])
    after = model.limit_slack(model.forward(model.into_limits(q), full=False)[0])
    assert before.min() < -0.1 and after.min() >= -1e-9
    kept = before.min(axis=1) >= 0
    assert kept.any()
    np.testing.assert_allclose(model.into_limits(q)[kept], q[kept], atol=1e-9)
    assert free.into_limits(q) is q


def test_a_limit_of_another_order_or_bone_on_the_joint_is_read_after_the_first(cmu):
    """A joint with more than one limit (``RigLimit.also``: another Euler order, or a control's limit
    with its ``offset``) is kept inside all of them: the slack is each limit's in turn, and the rig's
    turn into them (``RigLimit.clamp``) applies them in order, as Blender's constraints do."""
    clip, _ = cmu
    offset = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    second = RigLimit("ZYX", (-0.2, -0.3, -0.1), (0.2, 0.3, 0.4), offset=tuple(map(tuple, offset)))
    first = RigLimit("XYZ", (-0.5, -0.4, -np.inf), (0.5, 0.4, np.inf))
    both = RigLimit("XYZ", first.lower, first.upper, also=(second,))
    local = Rotation.from_rotvec(np.random.default_rng(0).normal(0.0, 0.6, (50, 3))).as_matrix()
    np.testing.assert_allclose(both.slack(local), np.hstack([first.slack(local), second.slack(local)]), atol=0)
    assert both.slack(local).shape == (50, 10)
    np.testing.assert_allclose(both.clamp(local), second.clamp(first.clamp(local)), atol=1e-12)
    assert (second.slack(both.clamp(local)) >= -1e-9).all() and (both.slack(local) < 0).any()
    np.testing.assert_allclose(second.angles(local), euler_angles(offset @ local, "ZYX"), atol=1e-12)
    skeleton, mapping = clip.skeleton, resolve_mapping(clip.skeleton)
    model = BodyModel(skeleton, mapping, limits={"left_upper_arm": both})
    q = model.into_limits(np.zeros((1, model.dof)) + 0.8 * np.eye(model.dof)[model.slices["left_upper_arm"].start])
    assert (model.limit_slack(model.forward(q, full=False)[0])[0, 4:] >= -1e-6).all()  # inside the last one
