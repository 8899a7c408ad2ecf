"""Lower-level rewards of the hierarchical search, estimated from motion data.

Mukai, Kuriyama, Kaneko 2003 (METHOD.md, "Hierarchical search" and "Reward
estimation from motion data"). For part ``i`` between keyframes ``t`` and
``t+1``::

    R̄_i(t) = Σ_{j ∈ J_i} N(δq_t^{i,j}, μ_t^{i,j}, σ_t^{i,j})

``δq`` is the change of joint angle ``j`` between the two keyframe poses,
``μ`` the change the real performer made between the reference frames picked
for those keyframes (``estimate_mu``; ``zero_mu`` is the paper's baseline
``R_i``) and ``σ`` one constant ``σ_c`` in the paper. Estimating ``σ`` per
joint from the data is the paper's future work; ``estimate_sigma`` is our
take on it (see its docstring).

Units: radians. Every angle displacement (``δq`` and ``μ``) is wrapped to
(-π, π] so a 359° step counts as -1°. The root translation (``q[..., :3]``,
file units) is never wrapped and belongs to no part.

Parts: ``part_dofs`` gives the DOF of the roles of each of the five parts of
``model.PARTS``. The pelvis (root) rotation belongs to none of them: it is
part of the simplified model's posture (the root of the variable-length
axes), searched and rewarded by the upper level.

The other terms of the search's objective live here too: the upper level's
balance cost ``B_p`` (``balance_cost``, from the support margin that
``balance`` measures), and ours, the absolute-posture term
(``posture_reward``) and the reach penalty's base (``limb_miss``).

Everything here is pure numpy broadcasting over leading axes, so a reward
can be evaluated for millions of candidate pairs at once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .config import REWARD, RewardConfig
from .model import PARTS

#: number of leading root-translation DOF in a model's DOF vector (file units, not angles)
N_TRANSLATION = 3
_SQRT_2PI = np.sqrt(2.0 * np.pi)
_TWO_PI = 2.0 * np.pi


def gaussian(x, mu, sigma):
    """N(x, μ, σ) = exp(-(x-μ)² / (2σ²)) / (√(2π) σ), broadcasting."""
    x, mu, sigma = np.asarray(x, float), np.asarray(mu, float), np.asarray(sigma, float)
    z = (x - mu) / sigma
    return np.exp(-0.5 * z * z) / (_SQRT_2PI * sigma)


def wrap(angle):
    """Angle(s) wrapped to (-π, π] (π stays π, -π becomes π)."""
    a = np.asarray(angle, float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def displacement(q_from, q_to):
    """δq = q_to − q_from over the last (DOF) axis, angles wrapped, root translation raw."""
    d = np.asarray(q_to, float) - np.asarray(q_from, float)  # a new array
    d[..., N_TRANSLATION:] = wrap(d[..., N_TRANSLATION:])
    return d


def part_dofs(model) -> dict[str, np.ndarray]:
    """part -> indices of the DOF of that part's roles (the five parts of ``model.PARTS``).

    Roles a rig lacks (optional shoulders, toes, ...) simply contribute no
    DOF. The pelvis rotation is in no part: it is the upper level's.
    """
    out = {}
    for part, (roles, _axis) in PARTS.items():
        idx = [np.arange(model.dof)[model.slices[r]] for r in roles if r in model.slices]
        out[part] = np.concatenate(idx).astype(int) if idx else np.zeros(0, int)
    return out


def estimate_mu(q_ref, ref_frames=None) -> np.ndarray:
    """μ_t = wrap(q̂_{t+1} − q̂_t): the performer's joint change between consecutive reference poses.

    Args:
        q_ref: (T, D) reference poses at the frames chosen for the T
            keyframes, or, with ``ref_frames``, a whole (N, D) retargeted
            clip; or a list of such (several reference clips, each with its
            own ``ref_frames`` list entry): μ is then the circular mean of
            the clips' wrapped displacements.
        ref_frames: optional (T,) frame indices into ``q_ref`` (a list of
            them for a list of clips).

    Returns:
        (T-1, D) target displacements (angles wrapped, root translation raw).
    """
    if isinstance(q_ref, (list, tuple)):
        frames = ref_frames if ref_frames is not None else [None] * len(q_ref)
        mus = np.stack([estimate_mu(q, f) for q, f in zip(q_ref, frames, strict=True)])
        out = mus.mean(0)
        out[:, N_TRANSLATION:] = np.arctan2(np.sin(mus[..., N_TRANSLATION:]).mean(0),
                                            np.cos(mus[..., N_TRANSLATION:]).mean(0))
        return out
    q = np.asarray(q_ref, float)
    if ref_frames is not None:
        q = q[np.asarray(ref_frames, int)]
    return displacement(q[:-1], q[1:])


def zero_mu(T: int, D: int) -> np.ndarray:
    """(T-1, D) zeros: the paper's baseline R_i (reward the joints for not moving)."""
    return np.zeros((T - 1, D))


def jitter_displacements(q_clip, ref_frames, jitter: int) -> np.ndarray:
    """(T-1, S, D) displacements between frame pairs around each reference pair.

    For the pair (R_t, R_{t+1}) the samples are wrap(q[R_{t+1}+b] − q[R_t+a])
    for a, b in [-jitter, jitter] (S = (2·jitter+1)², frames clipped to the
    clip). They are the displacements the performer made between phases
    that match the chosen ones up to ±jitter frames.
    """
    q = np.asarray(q_clip, float)
    r = np.asarray(ref_frames, int)
    off = np.arange(-jitter, jitter + 1)
    fa = np.clip(r[:-1, None, None] + off[None, :, None], 0, len(q) - 1)   # (T-1, K, 1)
    fb = np.clip(r[1:, None, None] + off[None, None, :], 0, len(q) - 1)    # (T-1, 1, K)
    fa, fb = np.broadcast_arrays(fa, fb)
    return displacement(q[fa.reshape(len(r) - 1, -1)], q[fb.reshape(len(r) - 1, -1)])


def _scale_to_mean(raw: np.ndarray, target: float, floor: float) -> np.ndarray:
    """σ = max(floor, s·raw) with s ≥ 0 chosen so that mean(σ) = target (bisection; monotone in s)."""
    if raw.size == 0:
        return raw
    if not np.any(raw > 0):
        return np.full_like(raw, target)
    lo, hi = 0.0, 1.0
    while np.maximum(floor, hi * raw).mean() < target:
        hi *= 2.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if np.maximum(floor, mid * raw).mean() < target:
            lo = mid
        else:
            hi = mid
    return np.maximum(floor, hi * raw)


def estimate_sigma(q_clip, ref_frames, *, sigma_c: float, floor: float, dofs=None,
                   config: RewardConfig = REWARD) -> np.ndarray:
    """σ_t^j per joint and keyframe pair, estimated from the data (the paper's future work).

    Choice (ours): σ should say how precisely the data pins the performer's
    displacement μ down. The user picks the reference frames by eye, so the
    phase of each keyframe is only known to a few frames; for each pair
    (R_t, R_{t+1}) we take the joint's displacements between all frame pairs
    within ±``config.jitter`` frames of the chosen ones (``jitter_displacements``)
    and use their spread (circular standard deviation about their mean,
    which is close to the wrapped μ). A joint moving fast through the
    keyframe (its displacement is phase-sensitive) or moving erratically gets
    a wide, tolerant Gaussian; a joint that holds still gets a sharp one.
    With several reference clips (lists for ``q_clip`` and ``ref_frames``)
    the samples of all clips are pooled about their common circular mean,
    so the take-to-take variation between performances adds to the spread.

    Normalisation, per keyframe pair: pair t's raw spreads are scaled by
    one factor ``s_t`` and floored, σ_t = max(``floor``, s_t·spread_t), with
    ``s_t`` chosen so that the mean of σ_t over ``dofs`` equals ``sigma_c``.
    The floor keeps a still joint from getting a near-infinite peak
    1/(√(2π)σ); the fixed mean keeps each pair's reward scale comparable
    with the constant-σ_c reward, so only the *relative* weights and
    tolerances of the joints change (as in the paper, σ sets a joint's share
    of the reward and its peak). Per pair, σ_t depends on the pair's own two
    reference frames only: a keyframe whose (suggested) reference frame
    changes changes the two pairs beside it, not every pair (re-learning
    after a drag stays local). Measured against one factor for all pairs
    (``scripts/evaluate.py``'s (d) over 12 draws of the reference frames
    within ±2 frames × 3 search seeds): MPJPE 2.48 ± 0.07 against 2.46 ±
    0.07 cm on the development pair, 3.85 ± 0.05 against 3.88 ± 0.05 cm on
    the second (mean ± standard error): the same.

    Measured (115_02 as reference, frames [0, 12, 24, 40, 56, 72, 90];
    σ_c = 0.2, floor = 0.05, ±2 frames): the held-out log-likelihood of the
    other take 115_10's own displacements (frames [0, 11, 21, 36, 48, 63,
    84]) under N(μ, σ) is 272.3 with estimated σ against 67.0 with constant
    σ_c (``tests/test_reward.py``'s held-out check).

    Args:
        q_clip: (N, D) retargeted reference clip, or a list of clips.
        ref_frames: (T,) reference frame per keyframe, or a list (one per clip).
        sigma_c: the mean σ (radians); must exceed ``floor``.
        floor: the smallest σ (radians).
        dofs: indices of the DOF to estimate and normalise over (default:
            every angle DOF, columns 3:). Other columns get ``sigma_c``.
        config: ``config.RewardConfig`` (``jitter``: the phase uncertainty in frames).

    Returns:
        (T-1, D) σ.
    """
    if not 0 <= floor < sigma_c:
        raise ValueError(f"need 0 <= floor < sigma_c, got floor={floor}, sigma_c={sigma_c}")
    jitter = config.jitter
    if isinstance(q_clip, (list, tuple)):
        samples = np.concatenate([jitter_displacements(q, r, jitter)
                                  for q, r in zip(q_clip, ref_frames, strict=True)], axis=1)
    else:
        samples = jitter_displacements(q_clip, ref_frames, jitter)
    D = samples.shape[-1]
    dofs = np.arange(N_TRANSLATION, D) if dofs is None else np.asarray(dofs, int)
    a = samples[..., dofs]
    # circular standard deviation sqrt(-2 ln R), R = mean resultant length (≈ std for small spreads)
    R = np.clip(np.hypot(np.cos(a).mean(1), np.sin(a).mean(1)), 1e-12, 1.0)
    spread = np.sqrt(-2.0 * np.log(R))
    sigma = np.full((samples.shape[0], D), float(sigma_c))
    for t, row in enumerate(spread):
        sigma[t, dofs] = _scale_to_mean(row, float(sigma_c), float(floor))
    return sigma


def joint_rewards(dq, mu, sigma) -> np.ndarray:
    """R̄ = Σ_j N(wrap(δq_j − μ_j), 0, σ_j) over the last (DOF) axis, broadcasting.

    ``dq`` (..., d) displacements of the DOF summed, ``mu`` and ``sigma``
    broadcastable to it (radians; file units for root translation). The distance is taken on the circle (δq and μ both
    wrapped), so μ near ±π is handled too. Every lower-level reward of the
    search is a sum of these.
    """
    return _densities(np.asarray(dq, float) - mu, np.asarray(sigma, float)).sum(-1)


def pair_rewards(a, b, mu, sigma) -> np.ndarray:
    """``joint_rewards(b[None] − a[:, None], mu, sigma)`` for every row pair: (A, B) from a (A, d), b (B, d).

    The same numbers, bit for bit, computed one DOF at a time: each DOF's (A, B) densities stay in
    cache instead of an (A, B, d) array, and are added in ``sum``'s order (sequential below 8
    terms; from 8 DOF on, ``sum`` adds pairwise, so that case goes through ``joint_rewards``).
    ``mu``, ``sigma``: (d,) or scalars (radians; file units for root translation).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a.shape[-1]
    mu, sigma = np.broadcast_to(mu, (d,)), np.broadcast_to(np.asarray(sigma, float), (d,))
    if d == 0 or d >= 8:
        return joint_rewards(b[None] - a[:, None], mu, sigma)
    out, buf = None, np.empty((len(a), len(b)))
    for j in range(d):
        np.subtract(b[None, :, j], a[:, None, j], out=buf)
        buf -= mu[j]
        # |δq − μ| ≤ π for every pair: the wrap below subtracts exactly 0, so it is skipped
        bound = max(b[:, j].max() - a[:, j].min() - mu[j], a[:, j].max() - b[:, j].min() + mu[j]) if len(buf) else 0.0
        _densities(buf, sigma[j], wrapped=bound <= np.pi)
        if out is None:
            out = buf.copy()
        else:
            out += buf
    return out


def _densities(z: np.ndarray, sigma, wrapped: bool = False) -> np.ndarray:
    """In place: z = δq − μ becomes N(z, 0, σ) on the circle (z wrapped to [-π, π] first unless
    ``wrapped`` says it is already); returns z."""
    if not wrapped:
        z -= _TWO_PI * np.rint(z / _TWO_PI)  # on the circle; N is even, so ±π either way gives the same value
    z /= sigma
    np.square(z, out=z)
    z *= -0.5
    np.exp(z, out=z)
    z /= _SQRT_2PI * sigma
    return z


def part_rewards(dq, mu, sigma, parts: Mapping[str, Sequence[int]]) -> dict[str, np.ndarray]:
    """R̄_i = ``joint_rewards`` over each part's DOF, vectorised over leading axes.

    Args:
        dq: (..., D) displacements between the two keyframe poses.
        mu: target displacements broadcastable to ``dq`` (e.g. (D,) for one
            keyframe pair, or (T-1, 1, 1, D) against (T-1, A, B, D)).
        sigma: σ broadcastable to ``dq`` (a scalar σ_c, or per joint).
        parts: part -> DOF indices (``part_dofs(model)``).

    Returns:
        part -> (...) reward.
    """
    dq = np.asarray(dq, float)
    mu, sigma = np.asarray(mu, float), np.asarray(sigma, float)
    out = {}
    for part, idx in parts.items():
        idx = np.asarray(idx, int)
        r = joint_rewards(dq[..., idx], _take(mu, idx), _take(sigma, idx))
        out[part] = np.broadcast_to(r, np.broadcast_shapes(r.shape, dq.shape[:-1]))
    return out


def _take(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The DOF ``idx`` of a per-DOF array (scalars and size-1 last axes broadcast as they are)."""
    return a if a.ndim == 0 or a.shape[-1] == 1 else a[..., idx]


def posture_reward(q, q_ref, sigma: float, weight: float) -> np.ndarray:
    """Absolute-posture term (ours): ``weight`` × mean_j N(wrap(q_j − q̂_j), 0, σ) over the last axis.

    Rewards a keyframe pose for staying near the reference pose q̂_t itself
    (not only moving like it). The mean over the DOF given (a part's) keeps
    ``weight`` meaning the same for parts with few or many DOF. ``q``
    (..., d), ``q_ref`` broadcastable to it; σ in radians.
    """
    return weight * gaussian(wrap(np.asarray(q, float) - q_ref), 0.0, sigma).mean(-1)


def balance_cost(margin: float | np.ndarray, scale: float) -> float | np.ndarray:
    """``B_p`` from the support margin: ``softplus(-margin / scale)``.

    ~0 (``exp(-margin/scale)``) deep inside the support, ln 2 on its edge, and
    growing linearly (``-margin / scale``) outside, smooth and strictly
    decreasing in the margin everywhere, so a search is always pushed toward
    the support's interior yet barely cares once it is well inside. An
    airborne pose (margin -inf) costs +inf. ``scale`` is in file units (the
    search uses ``Settings.balance_scale`` leg lengths; the margin is ``balance``'s geometry).
    """
    if scale <= 0:
        raise ValueError("scale must be positive")
    out = np.logaddexp(0.0, -np.asarray(margin, dtype=float) / scale)
    return float(out) if np.ndim(out) == 0 else out


def limb_miss(error: np.ndarray, *, unit: float, cap: float, out_of_reach: float, cap_out_of_reach: float) -> np.ndarray:
    """The reach penalty's base (ours): squared limb misses ``error`` (file units) beyond the smallest,
    in ``unit``, capped at ``cap``; at ``cap_out_of_reach`` when even the smallest misses by more than
    ``out_of_reach`` units (a target out of every candidate's reach must not drag the body away from
    the targets it can meet)."""
    cap = cap_out_of_reach if error.min() > out_of_reach * unit else cap
    return np.minimum(((error - error.min()) / unit) ** 2, cap)
