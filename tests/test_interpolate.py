"""Keyframe interpolation in DOF space, on a real retargeted clip and edge cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from core import balance
from core.bvh import read_bvh
from core.cli import character_model
from core.hierarchy import SimplifiedBody, planted_feet
from core.interpolate import _turned_between, hold_planted_feet, interpolate_keyframes, wrap_angle
from core.retarget import retarget
from core.targets import EFFECTORS, Keyframe, Target

CMU_02 = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
KEYS = np.array([0, 12, 24, 40, 56, 72, 90])


@pytest.fixture(scope="module")
def clip_q(shared_data):
    """(model, q) of 115_02 retargeted onto its own skeleton."""
    clip = read_bvh(shared_data / CMU_02)
    model, _ = character_model(clip)
    q = retarget(clip.to_motion(), model, model).q
    assert len(q) > KEYS[-1]
    return model, q


@pytest.fixture(scope="module")
def interpolated(clip_q):
    model, q = clip_q
    return interpolate_keyframes(KEYS, q[KEYS], model)


def in_betweens():
    return np.setdiff1d(np.arange(KEYS[0], KEYS[-1] + 1), KEYS)


def joint_angle_errors(model, a, b):
    """(N, roles) geodesic angle (degrees) between each joint's local rotation in poses a and b."""
    out = []
    for r in model.roles:
        ra, rb = model.compose(r, a[:, model.slices[r]]), model.compose(r, b[:, model.slices[r]])
        cos = (np.trace(np.swapaxes(ra, -1, -2) @ rb, axis1=-2, axis2=-1) - 1) / 2
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(out, 1)


def test_keys_reproduced_and_row_count(clip_q, interpolated):
    model, q = clip_q
    assert interpolated.shape == (KEYS[-1] - KEYS[0] + 1, model.dof)
    np.testing.assert_array_equal(interpolated[KEYS - KEYS[0]], q[KEYS])
    # a keyframe list not starting at 0: row i is frame frames[0] + i
    sub = KEYS[2:5]
    out = interpolate_keyframes(sub, q[sub], model)
    assert out.shape == (sub[-1] - sub[0] + 1, model.dof)
    np.testing.assert_array_equal(out[sub - sub[0]], q[sub])
    np.testing.assert_array_equal(out, interpolate_keyframes(sub + 1000, q[sub], model))  # only spacing matters


def test_no_overshoot_and_within_limits(clip_q, interpolated):
    model, q = clip_q
    keys = q[KEYS]
    for i, (a, b) in enumerate(itertools.pairwise(KEYS)):
        seg = interpolated[a + 1:b]
        ka, kb = keys[i], keys[i + 1]
        # angles: measured from the first key the short way round; translations as they are
        step = kb - ka
        step[3:] = wrap_angle(step[3:])
        rel = seg - ka
        rel[:, 3:] = wrap_angle(rel[:, 3:])
        lo, hi = np.minimum(0, step), np.maximum(0, step)
        assert np.all((rel >= lo - 1e-12) & (rel <= hi + 1e-12)), (a, b)
    finite = np.isfinite(model.lower)
    assert finite.sum() >= 40
    assert np.all(interpolated[:, finite] >= model.lower[finite])
    assert np.all(interpolated[:, finite] <= model.upper[finite])
    assert np.all((interpolated[:, 3:] > -np.pi) & (interpolated[:, 3:] <= np.pi))


def test_close_to_real_in_betweens(clip_q, interpolated):
    """In-between poses follow the real clip: mean joint-angle error (measured 4.1 deg, DOF 3.3 deg)."""
    model, q = clip_q
    idx = in_betweens()
    geodesic = joint_angle_errors(model, interpolated[idx], q[idx]).mean()
    dof = np.degrees(np.abs(wrap_angle(interpolated[idx, 3:] - q[idx, 3:]))).mean()
    # per-DOF linear interpolation (the short way round) as a baseline
    unwrapped = q[KEYS].copy()
    unwrapped[:, 3:] = np.unwrap(unwrapped[:, 3:], axis=0)
    linear = np.stack([np.interp(np.arange(KEYS[-1] + 1), KEYS, unwrapped[:, j]) for j in range(model.dof)], 1)
    linear_geodesic = joint_angle_errors(model, linear[idx], q[idx]).mean()
    print(f"mean joint-angle error vs real clip: {geodesic:.2f} deg (geodesic), {dof:.2f} deg (per DOF); "
          f"linear {linear_geodesic:.2f} deg")
    assert geodesic < 6.0 and dof < 6.0
    assert geodesic <= 1.05 * linear_geodesic
    # root translation follows the real path to a few percent of the leg length
    path_error = np.linalg.norm(interpolated[idx, :3] - q[idx, :3], axis=1).mean()
    assert path_error < 0.1 * model.leg_length


def test_fk_has_no_sudden_jumps(clip_q, interpolated):
    model, q = clip_q
    _, pos = model.forward(interpolated)
    _, real = model.forward(q[:KEYS[-1] + 1])
    per_frame = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max(1)  # (N-1,) max joint displacement
    for a, b in itertools.pairwise(KEYS):
        chord = np.linalg.norm(pos[b] - pos[a], axis=-1).max() / (b - a)
        # PCHIP slopes are at most 3x the key-to-key secant (measured FK ratio <= 2.0)
        assert per_frame[a:b].max() <= 3.0 * chord, (a, b, per_frame[a:b].max(), chord)
        step = np.abs(interpolated[b] - interpolated[a])
        step[3:] = np.abs(wrap_angle(interpolated[b, 3:] - interpolated[a, 3:]))
        dq = np.diff(interpolated[a:b + 1], axis=0)
        dq[:, 3:] = wrap_angle(dq[:, 3:])
        assert np.all(np.abs(dq) <= 3.0 * step / (b - a) + 1e-9), (a, b)
    # never faster than the real motion it was keyed from (measured 1.37 vs 2.06 file units/frame)
    assert per_frame.max() <= np.linalg.norm(np.diff(real, axis=0), axis=-1).max()


def test_wraps_the_short_way():
    d179 = np.radians(179.0)
    keys = np.array([[0.0, 0.0, 0.0, d179], [1.0, 0.0, 0.0, -d179]])
    out = interpolate_keyframes([0, 10], keys)
    assert out.shape == (11, 4)
    np.testing.assert_array_equal(out[[0, 10]], keys)
    assert np.all(np.abs(out[:, 3]) >= d179 - 1e-12)  # through +-180, never through 0
    assert np.abs(out[5, 3]) == pytest.approx(np.pi)
    assert np.all((out[:, 3] > -np.pi) & (out[:, 3] <= np.pi))
    np.testing.assert_allclose(out[:, 0], np.linspace(0, 1, 11))  # translations are not wrapped
    # several keys crossing +-180 with a cubic: monotone the short way (170 -> 190 -> 210 degrees)
    three = np.radians([[170.0], [-170.0], [-150.0]])
    out = interpolate_keyframes([0, 8, 16], three, angular=[True])
    unwrapped = np.degrees(np.unwrap(out[:, 0]))
    assert np.all(np.diff(unwrapped) > 0) and unwrapped[-1] == pytest.approx(210.0)


def test_wraps_root_yaw_on_real_model(clip_q):
    model, q = clip_q
    yaw = model.dof_names.index("pelvis.yaw")
    keys = np.repeat(q[:1], 2, axis=0)
    keys[:, yaw] = np.radians([179.0, -179.0])
    out = interpolate_keyframes([0, 4], keys, model)
    assert np.all(np.abs(out[:, yaw]) >= np.radians(179.0) - 1e-12)


def test_two_keyframes_are_linear(clip_q):
    model, q = clip_q
    keys = q[[10, 30]]
    out = interpolate_keyframes([10, 30], keys, model)
    s = np.linspace(0, 1, 21)[:, None]
    step = keys[1] - keys[0]
    step[3:] = wrap_angle(step[3:])
    np.testing.assert_allclose(out, np.where(np.arange(model.dof) >= 3, wrap_angle(keys[0] + s * step),
                                             keys[0] + s * step), atol=1e-12)


def test_limits_override_clips_in_betweens():
    keys = np.array([[0.0], [1.0]])
    out = interpolate_keyframes([0, 4], keys, lower=[0.0], upper=[0.5], angular=[False])
    np.testing.assert_allclose(out[:, 0], [0.0, 0.25, 0.5, 0.5, 1.0])  # keys as given, in-betweens clipped


def test_single_keyframe():
    out = interpolate_keyframes([7], np.ones((1, 5)))
    np.testing.assert_array_equal(out, np.ones((1, 5)))


@pytest.mark.parametrize("frames, q, match", [
    ([0, 5, 5], np.zeros((3, 4)), "strictly increasing"),
    ([0, 5, 3], np.zeros((3, 4)), "strictly increasing"),
    ([0, 5], np.zeros((3, 4)), "shape mismatch"),
    ([0, 5, 9], np.zeros(3), "2-D"),
    ([[0, 5]], np.zeros((2, 4)), "1-D"),
    ([0, 2.5], np.zeros((2, 4)), "integers"),
    ([], np.zeros((0, 4)), "empty"),
    ([0, 5], np.array([[0.0] * 4, [np.nan] * 4]), "NaN"),
    ([0, 10**7], np.zeros((2, 4)), "keyframe at frame 10000000 is beyond the frames"),
])
def test_bad_input_raises(frames, q, match):
    with pytest.raises(ValueError, match=match):
        interpolate_keyframes(frames, q)


def test_bad_input_with_model(clip_q):
    model, q = clip_q
    with pytest.raises(ValueError, match="model has"):
        interpolate_keyframes([0, 5], q[[0, 5], :-1], model)
    with pytest.raises(ValueError, match="lower must have shape"):
        interpolate_keyframes([0, 5], q[[0, 5]], model, lower=np.zeros(3))


def test_limited_joint_moves_inside_its_range_not_the_short_way(shared_data):
    """+150° -> -120° on a DOF limited to [-130°, 160°]: through 0°, never past the limit."""
    clip = read_bvh(shared_data / "cmu_115_02_pickup_box_bend_waist_30fps.bvh")
    model = character_model(clip)[0]
    i = model.dof_names.index("left_upper_arm.elevate")
    q = np.zeros((2, model.dof))
    q[:, i] = np.radians([150.0, -120.0])
    out = interpolate_keyframes([0, 10], q, model)
    values = np.degrees(out[:, i])
    assert np.all(np.diff(values) < 0)  # monotone down through 0
    assert values.min() >= -120 - 1e-9 and values.max() <= 150 + 1e-9
    assert abs(values[5] - 15.0) < 1e-6  # linear for two keys: the midpoint


@pytest.mark.parametrize("clip_name", ["cmu_002_01_walk_ccbase_60fps.bvh", "cmu_005_04_dance_arabesque_folding_arms_bending_back_ccbase_60fps.bvh"])
def test_turning_the_keyframes_turns_the_in_betweens(shared_data, clip_name):
    """Keyframes turned 37 deg about the vertical and moved give the same in-between poses, turned and
    moved (a cubic per world axis did not: up to 83 mm on the dance)."""
    from core.rotations import about_vertical

    clip = read_bvh(shared_data / clip_name)
    model, _ = character_model(clip)
    q = retarget(clip.to_motion(), model, model).q
    keys = np.linspace(0, len(q) - 1, 9).round().astype(int)
    turn, shift = about_vertical(np.array([np.radians(37.0)]))[0], np.array([500.0, 0.0, -500.0])
    turned = q[keys].copy()
    turned[:, :3] = q[keys, :3] @ turn.T + shift
    pelvis = model.slices["pelvis"]
    turned[:, pelvis] = model.decompose("pelvis", turn @ model.compose("pelvis", q[keys][:, pelvis]))
    _, a = model.forward(interpolate_keyframes(keys, q[keys], model))
    _, b = model.forward(interpolate_keyframes(keys, turned, model))
    sk, pelvis = model.skeleton, model.joint["pelvis"]
    body = [j for j in range(len(sk)) if j == pelvis or sk.is_ancestor(pelvis, j)]  # not a root above it
    miss = np.linalg.norm((b - shift) @ turn - a, axis=-1)[:, body].max()
    assert miss < 1e-6 * model.leg_length, f"in-betweens differ by {miss / model.leg_length:.2e} leg lengths"


def _held_spans(model, keys):
    """(pair index, foot) of the feet planted at both keyframes of a pair at one place."""
    tolerance = balance.default_tolerance(model)
    return [(i, foot) for i in range(len(keys) - 1) for foot in ("left_foot", "right_foot")
            if foot in set(planted_feet(model, keys[i])) & set(planted_feet(model, keys[i + 1]))
            and np.linalg.norm(keys[i].targets[foot].position - keys[i + 1].targets[foot].position) <= tolerance]


def _foot_off_blend(model, frames, q, spans, within: bool = False):
    """The largest distance (file units) of a held foot from the blend of its two keyframe positions;
    ``within``: only in the frames where the hip stands within the straight leg's reach of it."""
    _, pos = model.forward(q)
    lengths = SimplifiedBody(model).lengths
    worst = 0.0
    for i, foot in spans:
        a, b = frames[i] - frames[0], frames[i + 1] - frames[0]
        s = (np.arange(a, b + 1) - a)[:, None] / (b - a)
        j, hip = model.joint[foot], model.joint[foot.replace("foot", "thigh")]
        blend = (1 - s) * pos[a, j] + s * pos[b, j]
        off = np.linalg.norm(pos[a:b + 1, j] - blend, axis=1)
        if within:
            off = off[np.linalg.norm(blend - pos[a:b + 1, hip], axis=1) <= sum(lengths[foot.replace("foot", "leg")])]
        worst = max(worst, float(off.max(initial=0.0)))
    return worst


@pytest.mark.parametrize("clip_name, step", [(CMU_02, 6), ("cmu_002_01_walk_ccbase_60fps.bvh", 8)])
def test_a_foot_planted_at_two_keyframes_stays_there_between(shared_data, clip_name, step):
    """Keyframes every few frames of a real clip, its own poses: a foot planted at one place at both
    keyframes of a pair stays on the blend of its two positions in every frame between (DOF
    interpolation alone slid it by centimetres); keyframe rows, the other DOF and the limits kept."""
    clip = read_bvh(shared_data / clip_name)
    model, _ = character_model(clip)
    q = retarget(clip.to_motion(), model, model).q
    _, pos = model.forward(q)
    frames = np.arange(0, len(q), step)[:12]
    keys = [Keyframe(int(f), {e: Target(pos[f, model.joint[e]].copy()) for e in EFFECTORS}) for f in frames]
    spans = _held_spans(model, keys)
    assert len(spans) >= 4, spans  # the test needs planted feet
    plain = interpolate_keyframes(frames, q[frames], model)
    held = hold_planted_feet(SimplifiedBody(model), keys, plain)
    mm = 1000 * (0.056444 if clip_name == CMU_02 else 0.01)  # CMU units; the CC clips are in centimetres
    before, after = (_foot_off_blend(model, frames, x, spans) for x in (plain, held))
    assert before * mm > 3.0, before * mm  # interpolation alone slides the foot
    # where the hip stands within the straight leg's reach the foot is held exactly; a standing leg
    # is all but straight, so an in-between hip a little higher leaves it short by as much (1.5 mm)
    assert _foot_off_blend(model, frames, held, spans, within=True) * mm < 0.05
    assert after < 0.1 * before, (before * mm, after * mm)
    np.testing.assert_array_equal(held[frames - frames[0]], q[frames])
    assert np.all(held >= model.lower - 1e-12) and np.all(held <= model.upper + 1e-12)
    legs = np.concatenate([SimplifiedBody(model).part_index[p] for p in ("left_leg", "right_leg")])
    others = np.setdiff1d(np.arange(model.dof), legs)
    np.testing.assert_array_equal(held[:, others], plain[:, others])


def test_a_held_foot_pivoting_on_the_floor_keeps_its_pitch():
    """A planted foot held between two keyframes whose headings differ by 174° (a pivot on one foot, the
    dance's targets on another character) turns about the vertical with its pitch blended: a blend of
    the two direction vectors pointed it almost straight down half-way (its toes went 65 mm through the
    floor, the ankle's limit stopping it at -67°)."""
    pitch = np.radians(-13.7)

    def foot(yaw_deg):
        yaw = np.radians(yaw_deg)
        return np.array([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)])

    s = np.linspace(0, 1, 11)[:, None]
    turned = _turned_between(foot(142.5), foot(-31.6), s)
    np.testing.assert_allclose(np.degrees(np.arcsin(turned[:, 1])), -13.7, atol=1e-9)
    np.testing.assert_allclose(turned[[0, -1]], [foot(142.5), foot(-31.6)], atol=1e-12)
    yaws = np.degrees(np.arctan2(turned[:, 0], turned[:, 2]))
    np.testing.assert_allclose(np.diff(yaws), -17.41, atol=1e-9)  # the shorter way, evenly
    blend = (1 - s) * foot(142.5) + s * foot(-31.6)
    assert np.degrees(np.arcsin(blend[5, 1] / np.linalg.norm(blend[5]))) < -60  # what the old blend gave
