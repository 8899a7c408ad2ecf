"""Lower-level rewards estimated from motion data (core.reward)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from core.bvh import read_bvh
from core.cli import character_model
from core.config import RewardConfig
from core.model import PARTS
from core.retarget import retarget
from core.reward import (
    balance_cost,
    estimate_mu,
    estimate_sigma,
    gaussian,
    jitter_displacements,
    joint_rewards,
    pair_rewards,
    part_dofs,
    part_rewards,
    posture_reward,
    wrap,
    zero_mu,
)

REF_FRAMES = [0, 12, 24, 40, 56, 72, 90]       # 115_02: stand, reach, lowest, lift, hold, put back, stand
TRUTH_FRAMES = [0, 11, 21, 36, 48, 63, 84]     # 115_10 at matching phases
FILES = {"115_02": "cmu_115_02_pickup_box_bend_waist_30fps.bvh",
         "115_10": "cmu_115_10_pickup_box_bend_waist_30fps.bvh"}


@pytest.fixture(scope="module")
def clips(shared_data):
    """trial -> (model, retargeted q on its own skeleton)."""
    out = {}
    for trial, name in FILES.items():
        clip = read_bvh(shared_data / name)
        m = character_model(clip)[0]
        out[trial] = (m, retarget(clip.to_motion(), m, m).q)
    return out


# --- basics ---------------------------------------------------------------------------

def angle_dofs(model) -> np.ndarray:
    """Indices of the angle DOF of ``model`` (every DOF except the root's translation)."""
    return np.array([i for i, n in enumerate(model.dof_names) if n not in ("root.tx", "root.ty", "root.tz")])


def test_gaussian_is_the_normal_pdf():
    x = np.linspace(-2, 2, 41)[:, None]
    mu = np.array([-0.3, 0.0, 0.5])
    sigma = np.array([0.1, 0.2, 1.5])
    np.testing.assert_allclose(gaussian(x, mu, sigma), norm.pdf(x, mu, sigma), rtol=1e-12)
    assert gaussian(0.0, 0.0, 0.2) == pytest.approx(1 / (np.sqrt(2 * np.pi) * 0.2))


def test_wrap():
    assert wrap(np.pi) == pytest.approx(np.pi)
    assert wrap(-np.pi) == pytest.approx(np.pi)
    assert wrap(3 * np.pi) == pytest.approx(np.pi)
    assert wrap(-3 * np.pi) == pytest.approx(np.pi)
    assert wrap(2 * np.pi) == pytest.approx(0.0, abs=1e-12)
    a = np.array([[0.1, -0.1], [np.radians(359), np.radians(-359)], [7.0, -7.0]])
    w = wrap(a)
    assert w.shape == a.shape
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(w[1], np.radians([-1, 1]), atol=1e-12)


def test_mu_wraps_a_359_degree_step():
    q = np.zeros((2, 5))
    q[1, 4] = np.radians(359)
    q[1, 0] = 10.0                       # a root translation is never wrapped
    q[1, 3] = np.radians(-181)
    mu = estimate_mu(q)
    assert mu.shape == (1, 5)
    assert np.degrees(mu[0, 4]) == pytest.approx(-1.0)
    assert np.degrees(mu[0, 3]) == pytest.approx(179.0)
    assert mu[0, 0] == pytest.approx(10.0)
    np.testing.assert_array_equal(zero_mu(7, 49), np.zeros((6, 49)))


def test_part_dofs_cover_the_part_roles_not_the_pelvis(clips):
    m, _ = clips["115_02"]
    parts = part_dofs(m)
    assert set(parts) == set(PARTS)
    angles = angle_dofs(m)
    assert len(angles) == m.dof - 3 and 0 not in angles and 1 not in angles and 2 not in angles
    every = np.concatenate(list(parts.values()))
    assert len(every) == len(set(every.tolist()))           # disjoint
    pelvis = set(range(m.dof)[m.slices["pelvis"]])
    assert not pelvis & set(every.tolist())
    # all angle DOF except the pelvis rotation are in some part
    assert set(every.tolist()) == set(angles.tolist()) - pelvis
    names = [m.dof_names[i] for i in parts["left_arm"]]
    assert "left_forearm.flex" in names and all(n.startswith("left_") for n in names)


# --- μ on real data -------------------------------------------------------------------

def test_mu_on_the_reference_retarget(clips):
    _, q = clips["115_02"]
    mu = estimate_mu(q, REF_FRAMES)
    assert mu.shape == (len(REF_FRAMES) - 1, q.shape[1])
    expected = q[REF_FRAMES[1:]] - q[REF_FRAMES[:-1]]
    expected[:, 3:] = wrap(expected[:, 3:])
    np.testing.assert_allclose(mu, expected, atol=1e-12)
    np.testing.assert_allclose(mu, estimate_mu(q[REF_FRAMES]), atol=1e-12)
    assert np.all(np.abs(mu[:, 3:]) <= np.pi)
    # the reach down really moves the body: some joint changes by more than 20°
    assert np.abs(mu[1, 3:]).max() > np.radians(20)
    # identical frames: no displacement
    np.testing.assert_array_equal(estimate_mu(q, [30, 30, 30]), np.zeros((2, q.shape[1])))


def test_mu_from_several_clips_is_the_circular_mean():
    a = np.zeros((2, 4))
    b = np.zeros((2, 4))
    a[1, 3], b[1, 3] = np.radians(170), np.radians(-170)     # mean across ±π is π, not 0
    a[1, 0], b[1, 0] = 1.0, 3.0
    mu = estimate_mu([a, b])
    assert abs(wrap(mu[0, 3])) == pytest.approx(np.pi)
    assert mu[0, 0] == pytest.approx(2.0)


def _preference(clips, sigma):
    """(wins, total) over (keyframe pair, part): estimated μ rewards the truth's own displacement more than μ = 0."""
    m, q_ref = clips["115_02"]
    _, q_truth = clips["115_10"]
    parts = part_dofs(m)
    mu = estimate_mu(q_ref, REF_FRAMES)
    dq = estimate_mu(q_truth, TRUTH_FRAMES)           # the other take's own displacements
    est = part_rewards(dq, mu, sigma, parts)
    base = part_rewards(dq, zero_mu(len(REF_FRAMES), m.dof), sigma, parts)
    wins = {p: int(np.sum(est[p] > base[p])) for p in parts}
    return wins, sum(wins.values()), (len(REF_FRAMES) - 1) * len(parts)


def test_estimated_mu_prefers_the_real_performers_motion(clips):
    m, q_ref = clips["115_02"]
    _, total_wins, total = _preference(clips, 0.2)
    # measured: 19 / 30 (keyframe pair, part) at σ_c = 0.2 rad; the still phases are a coin toss
    assert total_wins > total / 2
    # summed over the motion (what the search maximises) every part prefers estimated μ
    _, q_truth = clips["115_10"]
    parts = part_dofs(m)
    dq = estimate_mu(q_truth, TRUTH_FRAMES)
    est = part_rewards(dq, estimate_mu(q_ref, REF_FRAMES), 0.2, parts)
    base = part_rewards(dq, zero_mu(len(REF_FRAMES), m.dof), 0.2, parts)
    for p in parts:
        assert est[p].sum() > base[p].sum(), p
    # on the moving phases (reach down, lowest, lift: pairs 0-2) estimated μ wins for the arms and torso
    for p in ("left_arm", "right_arm", "torso"):
        assert est[p][:3].sum() > base[p][:3].sum(), p



def test_estimated_mu_is_closer_to_the_other_take_on_moving_joints(clips):
    m, q_ref = clips["115_02"]
    _, q_truth = clips["115_10"]
    idx = np.concatenate(list(part_dofs(m).values()))
    mu = estimate_mu(q_ref, REF_FRAMES)[:, idx]
    dq = estimate_mu(q_truth, TRUTH_FRAMES)[:, idx]
    err_est, err_zero = np.abs(wrap(dq - mu)), np.abs(dq)
    # measured: closer for 88% of the (pair, joint) the other take moves > 5°, 93% > 10°, 98% > 20°
    moving = err_zero > np.radians(10)
    assert moving.sum() > 30
    assert np.mean(err_est[moving] < err_zero[moving]) > 0.85
    # rms joint error 10.6° with estimated μ against 28.9° with μ = 0
    assert np.sqrt(np.mean(err_est ** 2)) < 0.5 * np.sqrt(np.mean(err_zero ** 2))

def test_reward_peaks_at_mu(clips):
    m, q = clips["115_02"]
    parts = part_dofs(m)
    mu = estimate_mu(q, REF_FRAMES)[1]                     # the reach down
    peak = part_rewards(mu, mu, 0.2, parts)
    rng = np.random.default_rng(0)
    for _ in range(20):
        off = part_rewards(mu + rng.normal(0, 0.1, mu.shape), mu, 0.2, parts)
        for p in parts:
            assert off[p] < peak[p]
    for p, idx in parts.items():
        assert peak[p] == pytest.approx(len(idx) / (np.sqrt(2 * np.pi) * 0.2))
    # wrapping: δq = μ + 2π is the same displacement
    np.testing.assert_allclose(part_rewards(mu + 2 * np.pi, mu, 0.2, parts)["torso"], peak["torso"])


def test_part_rewards_batch_equals_loop():
    rng = np.random.default_rng(1)
    A, B, D = 4, 5, 12
    parts = {"a": np.array([3, 4, 5]), "b": np.array([6, 9, 11]), "c": np.array([7])}
    dq = rng.normal(0, 2.0, (A, B, D))
    mu = rng.normal(0, 0.5, D)
    sigma = rng.uniform(0.05, 0.5, D)
    batch = part_rewards(dq, mu, sigma, parts)
    for p, idx in parts.items():
        assert batch[p].shape == (A, B)
        for a in range(A):
            for b in range(B):
                expected = sum(norm.pdf(wrap(dq[a, b, j]), mu[j], sigma[j]) for j in idx)
                assert batch[p][a, b] == pytest.approx(expected, rel=1e-10)
    # per keyframe pair μ against a (T-1, A, B, D) batch
    mus = rng.normal(0, 0.5, (3, 1, 1, D))
    many = part_rewards(rng.normal(0, 1, (3, A, B, D)), mus, sigma, parts)
    assert many["a"].shape == (3, A, B)


# --- σ estimated from the data ----------------------------------------------------------

def test_sigma_floor_mean_and_variation():
    rng = np.random.default_rng(2)
    N, D = 120, 7
    q = np.zeros((N, D))
    q[:, 3] = rng.normal(0, 0.3, N)           # an erratic joint
    q[:, 4] = rng.normal(0, 0.05, N)          # a slightly jittery joint
    q[:, 5] = np.linspace(0, 3.0, N)          # a steadily moving joint (same displacement for any pair)
    q[:, 6] = 0.0                             # a still joint
    q[:, 0] = rng.normal(0, 10, N)            # root translation: not estimated
    frames = [10, 40, 70, 100]
    sigma = estimate_sigma(q, frames, sigma_c=0.2, floor=0.02, config=RewardConfig(jitter=3))
    assert sigma.shape == (3, D)
    assert np.all(sigma[:, 3:] >= 0.02 - 1e-12)
    np.testing.assert_allclose(sigma[:, 3:].mean(1), 0.2, rtol=1e-6)  # each pair's mean is σ_c
    assert np.all(sigma[:, 3] > sigma[:, 4])
    assert np.all(sigma[:, 4] > sigma[:, 6])
    np.testing.assert_allclose(sigma[:, 6], 0.02)
    np.testing.assert_allclose(sigma[:, :3], 0.2)
    with pytest.raises(ValueError):
        estimate_sigma(q, frames, sigma_c=0.2, floor=0.3)


def test_sigma_of_a_pair_depends_on_its_own_reference_frames_only(clips):
    """Moving one keyframe's reference frame changes σ of the two pairs beside it, no other (so a
    re-learn after a drag that changes a suggested frame rebuilds only the tables beside it)."""
    _, q = clips["115_02"]
    before = estimate_sigma(q, REF_FRAMES, sigma_c=0.2, floor=0.05)
    moved = list(REF_FRAMES)
    moved[3] += 3
    after = estimate_sigma(q, moved, sigma_c=0.2, floor=0.05)
    changed = [t for t in range(len(before)) if not np.array_equal(before[t], after[t])]
    assert changed == [2, 3]


def test_sigma_on_the_reference_clip(clips):
    m, q = clips["115_02"]
    sigma = estimate_sigma(q, REF_FRAMES, sigma_c=0.2, floor=0.05)
    angles = angle_dofs(m)
    assert sigma.shape == (len(REF_FRAMES) - 1, m.dof)
    assert np.all(sigma[:, angles] >= 0.05 - 1e-12)
    np.testing.assert_allclose(sigma[:, angles].mean(1), 0.2, rtol=1e-6)
    # larger where the data varies more: within each pair, ordered like the raw jitter spread of each joint
    spread = jitter_displacements(q, REF_FRAMES, 2)[..., angles].std(1)
    s = sigma[:, angles]
    for t in range(len(s)):
        above = s[t] > 0.05 + 1e-9
        assert np.corrcoef(spread[t, above], s[t, above])[0, 1] > 0.95, t
    # the waist bends while reaching down (pair 0, frame 12) and is still in the high hold (pair 4):
    # a wider σ for the phase-sensitive displacement, the floor for the still one
    flex = m.dof_names.index("spine.flex")
    assert sigma[0, flex] > np.radians(20)
    assert sigma[4, flex] < np.radians(5)



def test_estimated_sigma_explains_the_other_take_better(clips):
    """Held-out check: the log-likelihood of 115_10's own displacements under N(μ, σ).

    Same mean σ (σ_c), so the gain is the per-joint allocation alone.
    Measured (σ_c = 0.2, floor = 0.05, ±2 frames): 272.3 with estimated σ
    against 67.0 with constant σ_c (the figure ``reward.estimate_sigma`` and
    ``config.RewardConfig.jitter`` quote).
    """
    m, q_ref = clips["115_02"]
    _, q_truth = clips["115_10"]
    idx = np.concatenate(list(part_dofs(m).values()))
    mu = estimate_mu(q_ref, REF_FRAMES)
    dq = estimate_mu(q_truth, TRUTH_FRAMES)
    sigma = estimate_sigma(q_ref, REF_FRAMES, sigma_c=0.2, floor=0.05)
    ll_est = np.log(gaussian(wrap(dq - mu), 0.0, sigma)[:, idx]).sum()
    ll_const = np.log(gaussian(wrap(dq - mu), 0.0, 0.2)[:, idx]).sum()
    assert ll_est > ll_const + 100

def test_sigma_from_several_clips_adds_take_to_take_variation(clips):
    _, q2 = clips["115_02"]
    _, q10 = clips["115_10"]
    one = estimate_sigma(q2, REF_FRAMES, sigma_c=0.2, floor=0.0)
    both = estimate_sigma([q2, q10], [REF_FRAMES, TRUTH_FRAMES], sigma_c=0.2, floor=0.0)
    assert both.shape == one.shape
    assert both[:, 3:].mean() == pytest.approx(0.2, rel=1e-6)
    assert not np.allclose(both, one)


def test_posture_reward_peaks_at_the_reference(clips):
    m, q = clips["115_02"]
    parts = part_dofs(m)
    ref = q[REF_FRAMES]
    for idx in parts.values():
        at = posture_reward(ref[:, idx], ref[:, idx], 0.2, 3.0)
        away = posture_reward(q[[5, 18, 30, 46, 62, 78, 95]][:, idx], ref[:, idx], 0.2, 3.0)
        assert at.shape == (len(REF_FRAMES),)
        np.testing.assert_allclose(at, 3.0 / (np.sqrt(2 * np.pi) * 0.2))  # the peak: weight x N(0, 0, σ)
        assert np.all(at >= away)
        assert np.any(at > away)


@pytest.mark.parametrize("d", [1, 4, 6, 7, 8, 11])
def test_pair_rewards_are_joint_rewards_of_every_pair_bit_for_bit(d):
    """``pair_rewards`` (one DOF at a time, the wrap skipped where it cannot act) gives exactly the
    numbers of ``joint_rewards`` on the broadcast differences, with and without wrapping pairs."""
    rng = np.random.default_rng(d)
    for spread in (0.3, 4.0):  # all pairs within ±π of μ, and many beyond
        a, b = rng.normal(0, spread, (13, d)), rng.normal(0, spread, (9, d))
        mu, sigma = rng.normal(0, 0.5, d), rng.uniform(0.05, 0.5, d)
        got = pair_rewards(a, b, mu, sigma)
        assert got.shape == (13, 9)
        np.testing.assert_array_equal(got, joint_rewards(b[None] - a[:, None], mu, sigma))


def test_balance_cost_monotone_decreasing():
    m = np.linspace(-5, 5, 201)
    c = balance_cost(m, 0.5)
    assert (np.diff(c) < 0).all()
    assert c[-1] < 1e-3 and c[0] > 9.0
    assert balance_cost(0.0, 1.0) == pytest.approx(np.log(2))
    assert balance_cost(-np.inf, 1.0) == np.inf
    with pytest.raises(ValueError):
        balance_cost(0.0, 0.0)
