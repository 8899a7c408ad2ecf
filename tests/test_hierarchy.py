"""The simplified body (core.hierarchy): upper candidates, two-bone IK with swivels, placing, feet."""

from __future__ import annotations

import numpy as np
import pytest

from core import balance
from core.hierarchy import (
    LIMBS,
    UPPER_DIM,
    SimplifiedBody,
    Trunk,
    floor_level,
    free_floor,
    planted_feet,
    supporting_feet,
)
from core.model import BodyModel, RigLimit
from core.rotations import normalize
from core.targets import EFFECTORS, Keyframe, Target

from . import dev_problem
from .dev_problem import TRUTH_FRAMES

SWIVELS = 7
#: the rig's shin links lie ~2e-7 rad off their knee hinge plane, so a knee (one DOF) leaves the ankle
#: 0.7e-6 (left) / 1.6e-6 (right) units off a target in every candidate: "reached" means within this
REACHED = 1e-5


def ry(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@pytest.fixture(scope="module")
def dev(shared_data):
    problem = dev_problem.load(shared_data)
    char = problem.char
    q_truth = char.from_pose(problem.truth_rot, problem.truth_pos)
    keys = problem.keys(with_reference=False)
    body = SimplifiedBody(char, swivels=SWIVELS)
    out = []
    for t in (0, 2, 4):  # standing, lowest, holding
        seed = body.solve_upper(body.place(q_truth[TRUTH_FRAMES[t]], keys[t]), keys[t])
        upper = body.upper_candidates([seed], keys[t], 16, rng_seed=t)
        out.append((keys[t], seed, upper, body.candidates(upper, keys[t])))
    return {"char": char, "q_truth": q_truth, "keys": keys, "body": body, "cands": out}


def effector_distance(char, q, key, effector) -> float:
    _, pos = char.forward(q[None])
    return float(np.linalg.norm(pos[0, char.joint[effector]] - key.targets[effector].position))


def test_candidates_reach_the_targets(dev):
    char, body = dev["char"], dev["body"]
    for key, _, upper, cands in dev["cands"]:
        assert cands.q.shape == upper.shape
        for part, (effector, *_) in LIMBS.items():
            error = cands.limb_error[part]
            assert error.shape == (len(upper), SWIVELS)
            assert cands.limb_values[part].shape == (len(upper), SWIVELS, len(body.part_index[part]))
            reached = np.argwhere(error < REACHED)
            # the solved seed reaches: on its shell (within the solve's 5e-4 leg lengths; a straight limb is
            # clipped at 0.9999 of its length); measured up to 1.4e-4 of the limb
            assert error[0].min() < 5e-4 * sum(body.lengths[part]), part
            # half the candidates are sampled over the whole upper range, where limits stop some limbs:
            # measured 21-60 % of (candidate, swivel) pairs on target
            assert len(reached) >= 0.2 * error.size, (part, len(reached))
            for u, k in reached:
                q = cands.pose(int(u), {part: int(k)}, body)
                d = effector_distance(char, q, key, effector)
                assert d < REACHED, (part, u, k, d)
                if error[u, k] == 0.0:
                    assert d < 1e-6, (part, u, k, d)


def test_the_middle_swivel_gives_a_pose_its_own_limbs_back_straight_ones_too(dev):
    """Targets at a pose's own wrists and ankles: the middle swivel is that pose's own limbs. A limb
    bent 15° or more comes back link for link (0.1 mm, its upper link's frame to 0.05°). A straighter one
    keeps its upper link's twist to 1° (measured 0.88°: the IK's straight clip bends a straight leg a
    little, and below 15° ``model.hinge_axis`` blends the limb plane into the upper link's frame): the
    swivel's reference is the limb's bending direction, read from that frame where the limb is straight.
    Its knee position says nothing there (CMU's knee sits off the hip-ankle line by the skeleton's
    offsets): read so, a straight thigh was turned by up to 77°, its foot with it."""
    char, body, q_truth = dev["char"], dev["body"], dev["q_truth"]
    rot, pos = char.forward(q_truth, full=False)
    straight = []
    for f in range(0, len(q_truth), 5):
        key = Keyframe(f, {e: Target(pos[f, char.joint[e]].copy()) for e in EFFECTORS})
        mid = body.candidates(q_truth[f][None], key).pose(0, dict.fromkeys(LIMBS, SWIVELS // 2), body)
        got_rot, got_pos = char.forward(mid[None], full=False)
        for part, (_, upper, lower, end) in LIMBS.items():
            joints = [char.joint[r] for r in (upper, lower, end)]
            links = normalize(np.diff(pos[f, joints], axis=0))
            bent = np.degrees(np.arccos(np.clip(links[0] @ links[1], -1, 1))) >= 15.0
            frames = [r[char.joint[upper]] @ char.A[upper] for r in (got_rot[0], rot[f])]
            turn = np.degrees(np.arccos(np.clip((np.trace(frames[0].T @ frames[1]) - 1) / 2, -1, 1)))
            assert turn < (0.05 if bent else 1.0), (f, part, turn)
            moved = np.linalg.norm(got_pos[0, joints] - pos[f, joints], axis=1) * dev_problem.UNIT * 1000
            assert moved[0] < 0.1 and moved[2] < 0.1 and (moved[1] < 0.1 or not bent), (f, part, moved)
            straight.append(not bent)
    assert 0 < sum(straight) < len(straight)  # straight limbs and bent ones were both checked


def test_limb_error_is_the_fk_distance(dev):
    char, body = dev["char"], dev["body"]
    rng = np.random.default_rng(5)
    checked_missed = 0
    for key, _, upper, cands in dev["cands"]:
        for part, (effector, *_) in LIMBS.items():
            picks = [tuple(rng.integers(0, [len(upper), SWIVELS])) for _ in range(4)]
            picks += [tuple(np.unravel_index(np.argmax(cands.limb_error[part]), cands.limb_error[part].shape))]
            for u, k in picks:
                # every limb at its own candidate k: the limbs are independent chains off the torso
                q = cands.pose(int(u), dict.fromkeys(LIMBS, int(k)), body)
                d = effector_distance(char, q, key, effector)
                assert d == pytest.approx(cands.limb_error[part][u, k], abs=1e-6), (part, u, k)
                checked_missed += cands.limb_error[part][u, k] > 0.1
    assert checked_missed > 0  # joint limits did stop some limbs: the error is not trivially zero


def test_swivels_turn_the_elbow_about_the_axis_and_keep_the_wrist(dev):
    char, body = dev["char"], dev["body"]
    phi = np.degrees(np.linspace(-body.swivel_range, body.swivel_range, SWIVELS))
    checked, checked_part = 0, {}
    for key, _, upper, cands in dev["cands"]:
        for part, (effector, up, lower, _) in LIMBS.items():
            full = np.where((cands.limb_error[part] < REACHED).all(1))[0]
            for u in full:
                if checked_part.get(part, 0) >= 2:
                    break
                qs = np.stack([cands.pose(int(u), {part: k}, body) for k in range(SWIVELS)])
                _, pos = char.forward(qs)
                root, elbow, wrist = (pos[:, char.joint[r]] for r in (up, lower, effector))
                assert np.abs(root - root[0]).max() < 1e-9  # the swivel moves the limb only
                assert np.linalg.norm(wrist - key.targets[effector].position, axis=1).max() < REACHED
                axis = normalize(key.targets[effector].position - root[0])
                radial = elbow - root - ((elbow - root) @ axis)[:, None] * axis
                if np.linalg.norm(radial, axis=1).min() < 0.05 * sum(body.lengths[part]):
                    continue  # a straight limb has no swivel to measure
                radial = normalize(radial)
                # angles about the axis, measured from the middle swivel (the seed's own limb: next test)
                own = radial[SWIVELS // 2]
                angle = np.degrees(np.arctan2(np.cross(own, radial) @ axis, radial @ own))
                np.testing.assert_allclose(angle, phi, atol=1e-4, err_msg=f"{part} u={u}")
                checked += 1
                checked_part[part] = checked_part.get(part, 0) + 1
    assert checked >= 6


def test_reach_measures_the_overshoot(dev):
    char, body = dev["char"], dev["body"]
    _, seed, _, _ = dev["cands"][0]
    _, pos = char.forward(seed[None])
    for part, (effector, up, _, _) in LIMBS.items():
        a, b = body.lengths[part]
        shoulder = pos[0, char.joint[up]]
        direction = normalize(np.array([0.3, -0.2, 1.0]))
        for over in (0.5, 2.0, 7.0):
            key = Keyframe(0, {effector: Target(shoulder + direction * (a + b + over))})
            excess = float(body.reach(seed[None], key)[0])
            assert excess > 0
            assert excess == pytest.approx(over, abs=0.01 * (a + b)), (part, over)
        key = Keyframe(0, {effector: Target(shoulder + direction * 0.8 * (a + b))})
        assert body.reach(seed[None], key)[0] < 0  # comfortably within reach


def test_upper_candidates_start_with_the_seed_and_are_reachable(dev):
    body = dev["body"]
    for key, seed, upper, cands in dev["cands"]:
        assert body.reach(seed[None], key)[0] <= 2e-4 * dev["char"].leg_length  # on or inside the shells
        np.testing.assert_array_equal(upper[0], seed)
        assert len(upper) == 16
        # with 4 Sobol draws per candidate a few least-overstretched ones may fill up (measured: 1 of 16)
        reachable = cands.reach_excess <= 5e-4 * dev["char"].leg_length
        assert reachable[0] and reachable.mean() >= 0.75, reachable
        assert len({u.tobytes() for u in upper}) == len(upper)  # distinct postures
        np.testing.assert_allclose(cands.reach_excess, body.reach(upper, key))


def test_solve_upper_brings_every_target_within_reach(dev):
    char, body, keys = dev["char"], dev["body"], dev["keys"]
    for t in (0, 2, 4):
        key = keys[t]
        placed = body.neutral(key)
        for lift in ([0.0, 0.3, 0.0], [0.6, 0.0, -0.3]):  # lifted, and moved aside (feet and hands out)
            seed = placed.copy()
            seed[:3] += np.array(lift) * char.leg_length
            assert body.reach(seed[None], key)[0] > 0.05 * char.leg_length
            solved = body.solve_upper(seed, key)
            # measured: every axis on or inside its shell within 2.1e-4 leg lengths (20 evaluations; the
            # two-bone IK then leaves at most that, 0.2 mm on a 1 m leg, for refine to close)
            assert body.reach(solved[None], key)[0] < 5e-4 * char.leg_length, (t, lift)
            np.testing.assert_array_equal(solved, np.clip(solved, char.lower, char.upper))
            limbs = solved[char.slices["left_shoulder"].start:]  # limbs and head keep the seed's angles
            np.testing.assert_array_equal(limbs, seed[char.slices["left_shoulder"].start:])
    reachable = body.neutral(keys[0])
    if body.reach(reachable[None], keys[0])[0] <= 0:
        np.testing.assert_array_equal(body.solve_upper(reachable, keys[0]), reachable)  # nothing to do


def test_trunk_moves_the_limb_roots_as_the_whole_body_does(dev):
    char, body, q_truth = dev["char"], dev["body"], dev["q_truth"]
    rng = np.random.default_rng(2)
    for f in (0, 21, 48):
        seed = q_truth[f]
        trunk = Trunk(body, seed)
        params = rng.uniform(-0.5, 0.5, (20, UPPER_DIM)) * body.upper_range
        _, pos = char.forward(body.apply_upper(seed, params))
        roots = trunk.roots(params)
        for role, i in trunk.index.items():
            np.testing.assert_allclose(roots[:, i], pos[:, char.joint[role]], atol=1e-9)


def test_trunk_follows_limb_roots_hung_under_a_spine_joint(shared_data):
    """3ds Max Biped's thighs hang under its spine joint: the trunk moved them with the pelvis, up to
    0.39 units (2.2 cm) from where the whole-body FK put them when the spine bent."""
    from core.bvh import read_bvh
    from core.cli import character_model

    from .biped import biped_clip

    char = character_model(biped_clip(read_bvh(shared_data / dev_problem.TRUTH)))[0]
    assert char.skeleton.names[char.joint["pelvis"]] == "Bip01_Pelvis"
    body, rng = SimplifiedBody(char), np.random.default_rng(0)
    seed = np.clip(body.stance() + rng.uniform(-0.2, 0.2, char.dof), char.lower, char.upper)
    trunk = Trunk(body, seed)
    params = np.clip(rng.uniform(-0.5, 0.5, (50, UPPER_DIM)) * body.upper_range, *trunk.bounds())
    _, pos = char.forward(body.apply_upper(seed, params))
    roots = trunk.roots(params)
    for role, i in trunk.index.items():
        np.testing.assert_allclose(roots[:, i], pos[:, char.joint[role]], atol=1e-9)


def test_a_remembered_trunk_is_the_seeds_own_whatever_the_caller_does_to_its_array(dev):
    body, q_truth = dev["body"], dev["q_truth"]
    seed = q_truth[21].copy()
    trunk = body.trunk(seed)
    assert body.trunk(seed.copy()) is trunk  # the same seed: built once
    params = np.random.default_rng(4).uniform(-0.5, 0.5, (5, UPPER_DIM)) * body.upper_range
    before = trunk.roots(params)
    seed[:3] += 1.0  # the caller reuses its array
    np.testing.assert_array_equal(body.trunk(q_truth[21]).roots(params), before)
    assert body.trunk(seed) is not trunk


def test_a_remembered_solve_is_its_inputs_own_whatever_the_callers_do(dev, monkeypatch):
    """``solve_upper`` is remembered by the seed and the targets (the reference frames' pose fit and the
    search share a body): the same inputs are solved once and give the same posture, a caller changing
    what it got or its seed changes nothing remembered, and other targets are solved anew."""
    char, keys = dev["char"], dev["keys"]
    body, solves, solve = SimplifiedBody(char), [], SimplifiedBody._solve_upper
    monkeypatch.setattr(SimplifiedBody, "_solve_upper", lambda self, *a: solves.append(self) or solve(self, *a))
    seed = body.neutral(keys[2])
    seed[:3] += np.array([0.0, 0.3, 0.0]) * char.leg_length  # lifted: the solve moves the trunk
    solved = body.solve_upper(seed, keys[2])
    fresh = SimplifiedBody(char).solve_upper(seed, keys[2])
    np.testing.assert_array_equal(solved, fresh)
    solved[:3] += 1.0  # the caller changes its posture
    np.testing.assert_array_equal(body.solve_upper(seed.copy(), keys[2]), fresh)
    assert solves.count(body) == 1  # solved once
    moved = Keyframe(keys[2].frame, {**keys[2].targets, "left_hand": Target(keys[2].targets["left_hand"].position
                                                                             + [0.0, 0.1 * char.leg_length, 0.0])})
    np.testing.assert_array_equal(body.solve_upper(seed, moved), SimplifiedBody(char).solve_upper(seed, moved))
    assert not np.array_equal(body.solve_upper(seed, moved), fresh)


def test_apply_upper_over_several_seeds_moves_each_row_from_its_own_seed(dev):
    body, q_truth = dev["body"], dev["q_truth"]
    seeds = q_truth[[0, 21, 48]]
    params = np.random.default_rng(3).uniform(-0.5, 0.5, (9, UPPER_DIM)) * body.upper_range
    which = np.array([2, 0, 1, 1, 0, 2, 2, 0, 1])
    batched = body.apply_upper(seeds, params, which)
    for n, k in enumerate(which):
        np.testing.assert_allclose(batched[n], body.apply_upper(seeds[k], params[n:n + 1])[0], atol=1e-12)
    assert not np.allclose(batched[0], batched[1])  # the seeds differ, so do their rows


def test_upper_candidates_turn_with_the_problem(dev):
    """Turning the targets and the seed about the vertical and moving them turns every candidate."""
    char, body, keys = dev["char"], dev["body"], dev["keys"]
    key, seed = keys[2], body.neutral(keys[2])
    turn, shift = ry(np.radians(90.0)), np.array([30.0, 0.0, -12.0])
    turned_key = Keyframe(key.frame, {e: Target(turn @ t.position + shift) for e, t in key.targets.items()})
    turned_seed = body.neutral(turned_key)
    a = body.upper_candidates([body.solve_upper(seed, key)], key, 12, rng_seed=4)
    b = body.upper_candidates([body.solve_upper(turned_seed, turned_key)], turned_key, 12, rng_seed=4)
    _, pa = char.forward(a)
    _, pb = char.forward(b)
    # 1e-4 CMU units (6 µm): the solve's own precision (seeds 1e-14 apart, turned, end up to 9e-6 apart)
    np.testing.assert_allclose(pb, pa @ turn.T + shift, atol=1e-4)


@pytest.mark.parametrize("feet", [("left_foot",), ("right_foot",), ("left_foot", "right_foot")])
def test_neutral_stance_stands_over_any_supporting_foot(dev, feet):
    char, body, key = dev["char"], dev["body"], dev["keys"][0]
    q = body.neutral(Keyframe(0, {e: key.targets[e] for e in feet}))
    _, pos = char.forward(q[None])
    ankles = pos[0, [char.joint[e] for e in feet]].mean(0)
    np.testing.assert_allclose(ankles, np.mean([key.targets[e].position for e in feet], axis=0), atol=1e-9)
    assert pos[0, char.joint["pelvis"], 1] - ankles[1] > 0.8 * char.leg_length  # standing height


def test_place_undoes_a_turn_and_shift(dev):
    char, body, q_truth = dev["char"], dev["body"], dev["q_truth"]
    pelvis = char.slices["pelvis"]
    for f in (0, 36):
        q = q_truth[f]
        _, pos = char.forward(q[None])
        key = Keyframe(f, {e: Target(pos[0, char.joint[e]]) for e in EFFECTORS})
        turn, shift = ry(np.pi / 2), np.array([12.0, 0.5, -7.0])
        moved = q.copy()
        moved[:3] = turn @ q[:3] + shift
        moved[pelvis] = char.decompose("pelvis", turn[None] @ char.compose("pelvis", q[None, pelvis]))[0]
        _, moved_pos = char.forward(moved[None])
        np.testing.assert_allclose(moved_pos[0], pos[0] @ turn.T + shift, atol=1e-9)  # a rigid move indeed
        back = body.place(moved, key)
        _, back_pos = char.forward(back[None])
        for e in EFFECTORS:
            assert np.linalg.norm(back_pos[0, char.joint[e]] - key.targets[e].position) < 1e-6, (f, e)
        np.testing.assert_allclose(back[pelvis.stop:], q[pelvis.stop:], atol=1e-12)  # the shape is kept


def test_planted_and_supporting_feet(dev):
    """Planted: within the contact tolerance of the lowest foot target. Supporting (balance): also a
    foot raised less than its toe reach (on its toes), not one raised beyond it."""
    char, keys = dev["char"], dev["keys"]
    ground = min(keys[0].targets[f].position[1] for f in ("left_foot", "right_foot"))
    key = Keyframe(0, {e: Target(t.position * [1, 0, 1] + [0, ground, 0]) if e.endswith("foot") else t
                       for e, t in keys[0].targets.items()})  # both feet level
    both = ["left_foot", "right_foot"]
    assert planted_feet(char, key) == supporting_feet(char, key) == both
    for raised, other in (("left_foot", "right_foot"), ("right_foot", "left_foot")):
        reach = balance.toe_reach(char, raised.split("_")[0])
        assert 0.1 * char.leg_length < reach < 0.3 * char.leg_length  # an ankle-to-toe-tip length

        def lifted(height, raised=raised):
            targets = dict(key.targets)
            targets[raised] = Target(targets[raised].position + np.array([0.0, height, 0.0]))
            return Keyframe(0, targets)

        # within the tolerance (5 % of leg length) both are planted
        assert planted_feet(char, lifted(0.03 * char.leg_length)) == both
        assert planted_feet(char, lifted(0.5 * reach)) == [other]
        assert supporting_feet(char, lifted(0.5 * reach)) == both
        assert planted_feet(char, lifted(1.1 * reach)) == supporting_feet(char, lifted(1.1 * reach)) == [other]
    hands_only = Keyframe(0, {e: key.targets[e] for e in ("left_hand", "right_hand")})
    assert planted_feet(char, hands_only) == supporting_feet(char, hands_only) == []


def test_flatten_keeps_the_heading_and_takes_the_rest_pitch(dev):
    char, body = dev["char"], dev["body"]
    rng = np.random.default_rng(3)
    for foot in ("left_foot", "right_foot"):
        rest = normalize(char.link_directions(char.rest_world_rot[None], char.rest_world_pos[None])[foot][0])
        assert abs(np.degrees(np.arcsin(rest[1]))) > 1.0  # the rest foot is not horizontal: the test can tell
        now = normalize(rng.normal(size=(50, 3)))
        d = body.flatten(foot, now)
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.arcsin(d[:, 1]), np.arcsin(rest[1]), atol=1e-9)
        heading = np.arctan2(d[:, 0], d[:, 2]) - np.arctan2(now[:, 0], now[:, 2])
        np.testing.assert_allclose(np.cos(heading), 1.0, atol=1e-9)


@pytest.fixture(scope="module")
def cc_walk(shared_data):
    """A CC base walker (its rest pose raises the legs) at frames of its own clip, both feet planted."""
    from core.bvh import read_bvh
    from core.cli import character_model
    from core.retarget import retarget

    clip = read_bvh(shared_data / "cmu_007_01_walk_ccbase_60fps.bvh")
    char = character_model(clip)[0]
    q = retarget(clip.to_motion(), char, char).q
    pos = clip.to_motion().world()[1]
    body = SimplifiedBody(char, swivels=SWIVELS)
    out = []
    for f in range(0, len(q), 7):
        key = Keyframe(f, {e: Target(pos[f, char.joint[e]]) for e in ("left_hand", "right_hand", "left_foot",
                                                                       "right_foot")})
        if len(planted_feet(char, key)) == 2:
            seed = body.solve_upper(body.place(q[f], key), key)
            upper = body.upper_candidates([seed], key, 8, rng_seed=f)
            out.append((key, seed, upper, body.candidates(upper, key)))
        if len(out) == 3:
            break
    return {"char": char, "body": body, "cands": out}


@pytest.mark.parametrize("which", ["dev", "cc_walk"])
def test_planted_feet_are_flat_in_the_candidates(request, which):
    """Every leg candidate puts a planted foot at its standing pitch (``balance.standing_pose``: the rest
    pose's on CMU, level on CC base, whose rest raises the legs; before, CC feet were given the rest
    pose's pitch, 87.5° up, and held at the ankle's limits 52-70° up), to 0.5° (the turn of the heading
    towards the seed's takes the ankle's DOF as moving in proportion: measured 0.4° at most), unless an
    ankle limit stops it (a tenth of the candidates at most)."""
    data = request.getfixturevalue(which)
    char, body = data["char"], data["body"]
    checked = stopped = 0
    for key, _, _, cands in data["cands"]:
        for foot in planted_feet(char, key):
            part = foot.split("_")[0] + "_leg"
            rest = normalize(char.link_directions(*balance.standing_pose(char))[foot][0])
            shape = cands.limb_values[part].shape[:2]
            for u, k in np.argwhere(np.ones(shape, bool))[::5]:
                q = cands.pose(int(u), {part: int(k)}, body)
                d = normalize(char.link_directions(*char.forward(q[None]))[foot][0])
                stopped += abs(np.degrees(np.arcsin(d[1]) - np.arcsin(rest[1]))) >= 0.5
                checked += 1
    assert checked >= 10 and stopped <= 0.1 * checked, (checked, stopped)


def test_a_planted_foot_turns_less_than_its_knee_swivels(dev):
    """While the knee swivels (±60° over a posture's candidates) a planted foot keeps its heading as far as
    the ankle's limits let it (``SimplifiedBody._planted``): over the 7 swivels of each posture its
    heading spreads by a median 18.7°, 33.0° at most, on the development keyframes (when the foot
    followed the shin: 61.4° and 74.1°, so its balance was not its posture's)."""
    char, body = dev["char"], dev["body"]
    spreads = []
    for key, _, upper, cands in dev["cands"]:
        for foot in planted_feet(char, key):
            part = foot.split("_")[0] + "_leg"
            for u in range(len(upper)):
                q = np.stack([cands.pose(u, {part: k}, body) for k in range(SWIVELS)])
                d = normalize(char.link_directions(*char.forward(q, full=False))[foot] * [1.0, 0.0, 1.0])
                spreads.append(np.degrees(np.arccos(np.clip(d @ d[SWIVELS // 2], -1, 1))).max())
    assert len(spreads) >= 16 and np.median(spreads) < 25.0 and max(spreads) < 45.0, spreads


def test_a_target_no_posture_reaches_with_the_others_is_released(dev):
    char, body, keys = dev["char"], dev["body"], dev["keys"]
    leg = char.leg_length
    for key in keys:
        assert body.released(key) == set()  # the clip's own targets: all reachable together
    key = keys[0]
    ground = min(key.targets[f].position[1] for f in ("left_foot", "right_foot"))

    def moved(**offsets) -> Keyframe:
        targets = {e: Target(t.position * [1, 0, 1] + [0, ground, 0]) if e.endswith("foot") else t
                   for e, t in key.targets.items()}  # both feet on the ground
        return Keyframe(0, {e: Target(t.position + np.array(offsets.get(e, (0, 0, 0))) * leg)
                            for e, t in targets.items()})

    far = moved(left_hand=(4.0, 0.0, 0.0))
    assert body.released(far) == {"left_arm"}
    assert [s[0] for s in body.shells(far)] == ["right_arm", "left_leg", "right_leg"]
    # without the release the hand dragged feet and other hand out of reach (measured 12-165 cm on
    # the metarig); released, the others are brought within reach as if it were not targeted
    solved = body.solve_upper(body.neutral(far), far)
    assert body.reach(solved[None], far)[0] < 5e-4 * leg
    # a foot sunk far below the floor is the lowest (the "support"), yet it is the one out of reach
    assert planted_feet(char, moved(right_foot=(0.0, -3.0, 0.0))) == ["right_foot"]
    assert body.released(moved(right_foot=(0.0, -3.0, 0.0))) == {"right_leg"}
    # only the feet conflict, out to the sides beyond the hands: both on the ground, the one with the
    # least room (farther out) goes; one raised, the raised one goes and the footing stays
    hands = np.array([key.targets[h].position for h in ("left_hand", "right_hand")]) * [1, 0, 1]
    side, middle = normalize(hands[0] - hands[1]), hands.mean(0) + [0, ground, 0]

    def feet_out(left: float, right: float) -> Keyframe:
        return Keyframe(0, {**key.targets, "left_foot": Target(middle + left * leg * side),
                            "right_foot": Target(middle - right * leg * side)})

    apart = feet_out(1.5, 1.6)
    assert body.released(apart) == {"right_leg"}
    assert body.released(feet_out(1.6, 1.5)) == {"left_leg"}
    for raised in ("left_foot", "right_foot"):
        lifted = dict(apart.targets)
        lifted[raised] = Target(lifted[raised].position + np.array([0.0, 0.2 * leg, 0.0]))
        assert planted_feet(char, Keyframe(0, lifted)) == [f for f in ("left_foot", "right_foot") if f != raised]
        assert body.released(Keyframe(0, lifted)) == {raised.replace("foot", "leg")}


def test_root_span_bounds_the_limb_roots_in_every_posture(dev):
    char, body = dev["char"], dev["body"]
    lower, upper = char.lower.copy(), char.upper.copy()
    lower[~np.isfinite(lower)], upper[~np.isfinite(upper)] = -np.pi, np.pi
    _, pos = char.forward(np.random.default_rng(0).uniform(lower, upper, (5000, char.dof)))
    for (p, o), span in body.root_span.items():
        apart = np.linalg.norm(pos[:, char.joint[LIMBS[p][1]]] - pos[:, char.joint[LIMBS[o][1]]], axis=-1)
        assert apart.max() <= span + 1e-9, (p, o)
        # tight: the turning joints' chains only (measured within 0.4 % of the largest sampled)
        assert apart.max() >= 0.98 * span, (p, o, apart.max(), span)
    rest = char.rest_world_pos
    hips = np.linalg.norm(rest[char.joint["left_thigh"]] - rest[char.joint["right_thigh"]])
    assert body.root_span["left_leg", "right_leg"] == pytest.approx(hips)  # both hips ride on the pelvis
    assert body.root_span["left_arm", "left_arm"] == 0.0


def test_candidates_of_several_keyframes_are_each_keyframes_own(dev):
    body = dev["body"]
    (key0, _, upper0, _), (key2, _, upper2, _) = dev["cands"][0], dev["cands"][1]
    hands_only = Keyframe(0, {e: key2.targets[e] for e in ("left_hand", "right_hand")})
    pointing = Keyframe(0, {**key0.targets, "left_hand": Target(key0.targets["left_hand"].position,
                                                               normalize(np.array([0.0, -1.0, 1.0])))})
    floor = floor_level(dev["char"], [key2])  # free feet need a floor
    batches = [(upper0, key0, None), (upper2[:5], hands_only, floor), (upper2, key2, floor), (upper0[:3], pointing, None)]
    together = body.candidates_of(batches)
    for (upper, key, floor), both in zip(batches, together, strict=True):
        alone = body.candidates(upper, key, floor=floor)
        np.testing.assert_array_equal(both.q, alone.q)
        np.testing.assert_allclose(both.reach_excess, alone.reach_excess, rtol=0, atol=1e-12)
        for part in LIMBS:
            assert both.limb_values[part].shape == alone.limb_values[part].shape, part
            np.testing.assert_allclose(both.limb_values[part], alone.limb_values[part], rtol=0, atol=1e-12)
            np.testing.assert_allclose(both.limb_error[part], alone.limb_error[part], rtol=0, atol=1e-12)
    # untargeted limbs keep their seed (one candidate); the pointing hand turns to its direction
    assert together[1].limb_values["left_leg"].shape[1] == 1
    assert not np.allclose(together[3].limb_values["left_arm"], together[0].limb_values["left_arm"][:3])
    assert together[3].limb_error["left_arm"].min() < REACHED


def test_place_tilted_undoes_any_turn_and_shift(dev):
    """A pose turned upside down (and about a slanted axis) and moved: the 3-D fit puts the untouched
    pose back onto its targets exactly; targets on a line fix no such turn."""
    from scipy.spatial.transform import Rotation

    char, body, q_truth = dev["char"], dev["body"], dev["q_truth"]
    q = q_truth[TRUTH_FRAMES[2]]
    _, pos = char.forward(q[None])
    turn = Rotation.from_rotvec([2.9, 0.4, -0.3]).as_matrix()
    shift = np.array([1.0, 4.0, -2.0]) * char.leg_length
    key = Keyframe(0, {e: Target(turn @ pos[0, char.joint[e]] + shift) for e in EFFECTORS})
    placed = body.place_tilted(q, key)
    for e in EFFECTORS:
        assert effector_distance(char, placed, key, e) < 1e-9 * char.leg_length, e
    _, upright = char.forward(body.place(q, key)[None])
    assert max(np.linalg.norm(upright[0, char.joint[e]] - key.targets[e].position) for e in EFFECTORS) \
        > 0.5 * char.leg_length  # the upright fit cannot stand it on these targets
    line = Keyframe(0, {e: Target(np.array([0.0, 0.0, 0.3 * i]) * char.leg_length) for i, e in enumerate(EFFECTORS)})
    assert body.place_tilted(q, line) is None


def test_a_limb_candidate_the_rig_would_turn_back_counts_as_missing(dev):
    """With the rig's own limits (``BodyModel.limits``), a limb candidate's error adds, in quadrature, how
    far the rig would move its effector turning its limited joints back into range (``rig_clamp``: the
    excess times the joint's rest distance to the effector), the chest's as an upper candidate has it;
    a candidate inside the limits, and every candidate of a limb no limited joint carries, keeps its miss."""
    char, (key, _, upper, free) = dev["char"], dev["cands"][2]
    sk, mapping = char.skeleton, {r: char.skeleton.names[j] for r, j in char.joint.items()}
    wide = RigLimit("XYZ", (-3.0,) * 3, (3.0,) * 3)
    probe = BodyModel(sk, mapping, limits={"left_upper_arm": wide, "chest": wide})

    def angles(role, values):  # the Euler angles, from the slack within the wide range
        return 3.0 - probe.role_limit_slack(role, values.reshape(-1, values.shape[-1]))[:, 0::2]

    arm = angles("left_upper_arm", free.limb_values["left_arm"][..., 2:5])
    chest = angles("chest", upper[:, char.slices["chest"]])
    # ranges about the candidates' medians: some candidates inside, some outside
    limits = {"left_upper_arm": RigLimit("XYZ", tuple(np.median(arm, 0) - 0.3), tuple(np.median(arm, 0) + 0.3)),
              "chest": RigLimit("XYZ", tuple(np.median(chest, 0) - 0.05), tuple(np.median(chest, 0) + 0.05))}
    limited = BodyModel(sk, mapping, limits=limits)
    body = SimplifiedBody(limited, swivels=SWIVELS)
    cands = body.candidates(upper, key)
    for part in ("right_leg", "left_leg"):
        np.testing.assert_array_equal(cands.limb_error[part], free.limb_error[part])
    for part in ("left_arm", "right_arm"):
        clamp = body.rig_clamp(part, cands.limb_values[part], upper)
        np.testing.assert_allclose(cands.limb_error[part], np.hypot(free.limb_error[part], clamp), atol=1e-12)
    inside = (limited.role_limit_slack("left_upper_arm", cands.limb_values["left_arm"][..., 2:5].reshape(-1, 3))
              .min(axis=1) >= 0).reshape(cands.limb_error["left_arm"].shape)
    chest_in = limited.role_limit_slack("chest", upper[:, char.slices["chest"]]).min(axis=1) >= 0
    assert inside.any() and (~inside).any() and chest_in.any() and (~chest_in).any()
    clamp = body.rig_clamp("left_arm", cands.limb_values["left_arm"], upper)
    assert np.all(clamp[inside & chest_in[:, None]] == 0) and np.all(clamp[~inside | ~chest_in[:, None]] > 0)
    right = body.rig_clamp("right_arm", cands.limb_values["right_arm"], upper)  # the chest's alone
    assert np.all(right[chest_in] == 0) and np.all(right[~chest_in] > 0)


def test_the_floor_under_a_free_foot_comes_from_the_foot_targets(dev):
    """``floor_level``: the lowest foot target of every keyframe less that ankle's height standing, one
    level for the problem (a raised foot target, on a step or kicking, does not lift it); unknown with no
    foot target anywhere. ``free_floor``: the feet a keyframe leaves free, and whether the body stands on
    them (no targeted foot stands on the floor)."""
    char = dev["char"]

    def key(frame, **feet):
        return Keyframe(frame, {"left_hand": Target(np.zeros(3)),
                                **{f: Target(np.array([0.0, y, 0.0])) for f, y in feet.items()}})

    lh, rh = balance.ankle_height(char, "left"), balance.ankle_height(char, "right")
    assert lh > 0 and rh > 0
    keys = [key(0, left_foot=1.0, right_foot=1.5), key(10), key(20, right_foot=9.0), key(30, left_foot=0.9 + lh - rh)]
    assert floor_level(char, keys) == pytest.approx(min(1.0 - lh, 0.9 - rh))
    assert floor_level(char, [key(0), key(10)]) is None
    floor = floor_level(char, keys)
    assert free_floor(char, keys[1], floor) == ({"left_foot": floor, "right_foot": floor}, True)
    assert free_floor(char, keys[3], floor) == ({"right_foot": floor}, False)  # it stands on its targeted foot
    assert free_floor(char, keys[2], floor) == ({"left_foot": floor}, True)  # its targeted foot is raised
    assert free_floor(char, keys[0], floor) == ({}, False) and free_floor(char, keys[1], None) == ({}, False)
