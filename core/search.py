"""The keyframe search: a finite-horizon MDP over candidate postures.

State = (keyframe t, simplified posture u), action = the next keyframe's
posture, reward ``R_p(t) = -B_p(u_t) + Σ_i F_i(u_t, u_{t+1})`` (paper §2)
where ``F_i`` feeds back the best lower-level reward of part ``i`` between
the two postures (max over the part's swivel candidates of
``R̄_i = Σ_j N(δq_j, μ_j, σ_j)``). Ours: the torso's ``F`` also scores the
pelvis rotation, so the root does not swing freely; an absolute-posture
term around the reference ``q̂_t`` (weight ``posture_weight``, 0 for the
paper's reward); and a steep, capped penalty for limb candidates that joint
limits keep off their targets.

Solving:
1. upper chain: exact backward value iteration (``solver="dp"``, the optimum a
   learner converges to) or tabular Q-learning as in the paper
   (``solver="qlearning"``);
2. lower chains: given the chosen postures, each limb's own chain over its
   swivel candidates, again by value iteration;
3. (dp) the same for the best sequences through each keyframe's top
   ``k_best`` postures, keeping the best: the upper chain scores limbs
   optimistically (best swivel pair per transition), so one of these may
   beat the first. ``alternatives(t)`` serves the same set.
Candidates and tables are cached per keyframe, keyframe pair and candidate
row, so moving one keyframe's target recomputes only what depends on it
(*re-learning*): that keyframe's candidates, the postures its neighbours
sample around its solved seed (``Search._seeds``), and the limb pairs of
those rows in the four tables around it; and the same for the keyframes
that borrow its heading, if it lends one that changed (keyframes whose
targets fix none or whose reference frame is unlike them,
``Search._borrowed_yaws``). Candidates are sampled with a per-keyframe
seed, so the result equals a solve from scratch.

This stage chooses among candidates; building them is ``hierarchy``'s job
and polishing the result ``refine``'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import balance
from .config import Settings
from .hierarchy import (
    FEET,
    LIMBS,
    Candidates,
    SimplifiedBody,
    floor_level,
    free_feet,
    planted_feet,
    supporting_feet,
)
from .model import BodyModel
from .reward import (
    balance_cost,
    joint_rewards,
    limb_miss,
    pair_rewards,
    part_dofs,
    part_rewards,
    posture_reward,
)
from .targets import Keyframe, same_targets, targets_key


@dataclass
class Solution:
    """Result of a search.

    Attributes:
        q: (T, D) keyframe poses.
        upper: (T,) chosen upper candidate per keyframe.
        limbs: part -> (T,) chosen swivel candidate.
        value: the objective Σ_t R_p(t) of the chosen sequence (lower chains exact).
        balance: (T,) B_p of the chosen postures.
    """

    q: np.ndarray
    upper: np.ndarray
    limbs: dict[str, np.ndarray]
    value: float
    balance: np.ndarray


def _best_miss(cands: Candidates) -> float:
    """The best posture's worst limb miss (file units) of a candidate set, each limb at its best swivel."""
    return float(np.max([e.min(axis=1) for e in cands.limb_error.values()], axis=0).min())


class Search:
    """Cached search over a keyframe chain.

    Args:
        model: the character.
        keyframes: the T keyframes (targets).
        mu, sigma: (T-1, D) target displacements and spreads (radians).
        reference: (T, D) retargeted reference poses q̂_t, or None.
        settings: search settings and numbers (``config.Settings``).
        unfit: keyframes whose reference pose is unlike their targets (``reference.misfits``: a
            frame of the clip fits them far better): it is not turned by its own fit to them, which
            is then no heading (a walk's other stride fits best turned round), but faces as the
            nearest keyframe that has one (``_borrowed_yaws``, ``lender``).
        body: the simplified body of ``model`` to search with, for its remembered trunks and solves (a
            caller that also fits the reference's frames, ``pipeline.Generator``, shares its own); its
            swivels and numbers are the search's (by default ``settings``' swivels and hierarchy).
    """

    def __init__(self, model: BodyModel, keyframes: list[Keyframe], mu: np.ndarray, sigma: np.ndarray,
                 reference: np.ndarray | None = None, settings: Settings | None = None, *,
                 unfit: set[int] = frozenset(), body: SimplifiedBody | None = None):
        self.model, self.keyframes, self.unfit = model, list(keyframes), frozenset(unfit)
        self._floor = floor_level(model, self.keyframes)
        # copies: the caches compare the next μ and σ with these (a caller may change its arrays)
        self.mu, self.sigma, self.reference = np.array(mu), np.array(sigma), reference
        self.settings = settings or Settings()
        self.body = body or SimplifiedBody(model, swivels=self.settings.swivels, config=self.settings.hierarchy)
        if self.body.model is not model:
            raise ValueError("the search's body is another model's")  # a caller's bug, not bad input
        self.parts = part_dofs(model)
        self.torso_index = np.concatenate([np.arange(model.dof)[model.slices["pelvis"]], self.parts["torso"]])
        self._candidates: list[Candidates | None] = [None] * len(keyframes)
        self._primaries: list[np.ndarray | None] = [None] * len(keyframes)
        self._tilted: dict[int, np.ndarray] = {}  # keyframe -> its tilted seed, where upright ones miss (``_build``)
        self._tilts: dict[tuple, tuple] = {}  # (pose, targets) -> ``_tilt``'s seed and its best miss
        self._borrowed: list[float | None] | None = None  # ``_borrowed_yaws``, found when first needed
        self._lenders: list[int | None] = []  # ``lender``, found with them
        self._rows: list[tuple] = [((), {})] * len(keyframes)  # per keyframe: ((targets, seed), {posture: its row})
        self._balance: list[np.ndarray | None] = [None] * len(keyframes)
        self._tables: list[tuple | None] = [None] * (len(keyframes) - 1)
        # (pair, limb) -> the last pure pair rewards built there and the rows they were built for; they
        # outlive the table, so a table rebuilt after a drag beside it computes only its new rows' pairs
        self._pairs: dict[tuple[int, str], tuple] = {}
        self.rebuilt = 0  # candidate sets built so far (for tests and benchmarks)
        self.rows_built = 0  # upper candidates whose limbs and balance were built (the rest were known)
        self.pairs_built = 0  # upper-candidate pairs whose limb pair rewards were computed, per limb

    # --- caches --------------------------------------------------------------------

    def set_keyframe(self, t: int, keyframe: Keyframe) -> None:
        """Replace keyframe ``t`` (a moved target): invalidates what it touches only (and the keyframes
        whose heading it lends, ``_borrowed_yaws``, when that changes, and those leaving a foot free whose
        floor it moves, ``free_feet``)."""
        t = range(len(self.keyframes))[t]  # negative indices too; IndexError past the end
        self.keyframes[t] = keyframe
        before, self._borrowed = self._borrowed, None
        self._invalidate(t)
        floor, self._floor = self._floor, floor_level(self.model, self.keyframes)
        if floor != self._floor:  # a keyframe leaving a foot free stands on the floor the foot targets give
            for u in range(len(self.keyframes)):
                if u != t and self.free_feet(u):
                    self._invalidate(u)
        if before is not None:
            for u, (a, b) in enumerate(zip(before, self._borrowed_yaws(), strict=True)):
                if a != b and u != t:
                    self._invalidate(u)

    def _invalidate(self, t: int) -> None:
        """Forget keyframe t's solved seed, its and its neighbours' candidates and the tables they touch."""
        self._primaries[t] = None
        # the neighbours' candidates are seeded from t's solved seeds too
        for s in range(max(t - 1, 0), min(t + 2, len(self.keyframes))):
            self._candidates[s] = self._balance[s] = None
        for pair in range(t - 2, t + 2):
            if 0 <= pair < len(self._tables):
                self._tables[pair] = None
        self._last = None  # alternatives need a new solve

    def update(self, keyframes: list[Keyframe], mu: np.ndarray, sigma: np.ndarray, reference: np.ndarray | None,
               *, moved: set[int] = frozenset(), unfit: set[int] | None = None) -> None:
        """New targets and rewards: rebuild the keyframes whose targets differ from the cached ones
        (compared exactly, so a caller that lost track of an edit cannot leave a stale candidate set;
        ``moved`` are rebuilt in any case), those whose reference pose changed or that became or
        ceased to be ``unfit`` (None: as before), and the tables whose μ or σ changed."""
        changed = set(moved) | {t for t, (old, new) in enumerate(zip(self.keyframes, keyframes, strict=True))
                                if not same_targets(old, new)}
        if unfit is not None:
            changed |= self.unfit ^ set(unfit)
            self.unfit = frozenset(unfit)
        if (reference is None) != (self.reference is None):
            changed |= set(range(len(keyframes)))
        elif reference is not None:
            changed |= {t for t in range(len(keyframes)) if not np.array_equal(reference[t], self.reference[t])}
        stale_pairs = {t for t in range(len(self._tables))
                       if not (np.array_equal(mu[t], self.mu[t]) and np.array_equal(sigma[t], self.sigma[t]))}
        # copies: the caches compare the next μ and σ with these (a caller may change its arrays)
        self.mu, self.sigma, self.reference = np.array(mu), np.array(sigma), reference
        for t in sorted(changed):
            self.set_keyframe(t, keyframes[t])
        for t in range(len(keyframes)):
            self.keyframes[t] = keyframes[t]
        for pair in stale_pairs:
            self._tables[pair] = None
        self._last = None

    def candidates(self, t: int) -> Candidates:
        """Keyframe t's candidates; every set still missing is built with it (``_build``)."""
        if self._candidates[t] is None:
            self._build([s for s, c in enumerate(self._candidates) if c is None])
        return self._candidates[t]

    @property
    def placed(self) -> bool:
        """Whether candidates start from the reference pose placed on the targets."""
        return self.settings.use_reference_seed and self.reference is not None

    def _balance_cost(self, poses: np.ndarray, t: int) -> np.ndarray:
        """Weighted B_p of poses at keyframe ``t``."""
        st = self.settings
        return st.balance_weight * balance_terms(self.model, poses, self.keyframes[t], st.balance_scale, st.load,
                                                 self.free_feet(t))

    def free_feet(self, t: int) -> dict[str, float]:
        """The feet keyframe ``t`` leaves without a target -> the floor under them (``hierarchy.floor_level``
        over every keyframe; none when no keyframe targets a foot)."""
        return free_feet(self.keyframes[t], self._floor)

    def _primary(self, t: int) -> np.ndarray:
        """Keyframe t's own solved seed (cached): the reference pose q̂_t placed on the targets when
        candidates start from it, else (the μ = 0 baseline must not see the reference) the neutral
        stance placed on them; moved the least so every targeted limb can reach
        (``SimplifiedBody.solve_upper``)."""
        if self._primaries[t] is None:
            key, body, yaw = self.keyframes[t], self.body, self._borrowed_yaws()[t]
            turned = t in self.unfit and yaw is not None  # as its lender is, not by its own fit
            self._primaries[t] = body.solve_upper(body.place(self.reference[t], key, yaw, fit_turn=not turned)
                                                  if self.placed else body.neutral(key, yaw), key)
        return self._primaries[t]

    def _borrowed_yaws(self) -> list[float | None]:
        """Per keyframe whose targets fix no heading (one target, or none apart horizontally:
        ``SimplifiedBody.place_yaw``, ``neutral_yaw``) or whose reference pose is unlike them
        (``unfit``), the yaw (radians) its seed takes; None for the others. From the nearest keyframe
        that fixes one (the earlier on a tie): a reference pose turns as the one placed there does, an
        unfit one faces as it does (its own turn in the clip is no guide either: across a jump of the
        frames the performer turned 82 deg, and so did the body), a neutral stance faces as that one
        does. When no keyframe fixes
        one: the reference's effectors at every keyframe fitted onto all their targets at once, or,
        for neutral stances, facing the targets' travel from the first keyframe to the last (0 when
        they do not travel). Without it such a keyframe faced a fixed axis of the world, so turning
        the problem moved its pose by up to 1.41 m (one-target keyframes turned 137°,
        ``tests/test_reach.py``); an unfit keyframe too when none can lend (``lender`` None): on three
        such problems (a walk's two keyframes against another walk, both unfit) it faced 2-120 deg off
        the walker's heading, 50 on average, where each keyframe's own fit gave 46-134, 95 (a review's
        measurement). A drag at a keyframe that lends its heading rebuilds its borrowers too
        (``set_keyframe``)."""
        if self._borrowed is None:
            body, keys = self.body, self.keyframes
            if self.placed:
                pos = self.model.forward(self.reference, full=False)[1]
                points = [body.fit_points(self.reference[t], k, pos[t]) for t, k in enumerate(keys)]
                own = [None if t in self.unfit else body.place_yaw(*p) for t, p in enumerate(points)]
            else:
                own = [body.neutral_yaw(k) for k in keys]
            fixed = [t for t, y in enumerate(own) if y is not None]
            if fixed:
                whole = None
            elif self.placed:
                whole = body.place_yaw(*(np.concatenate(p) for p in zip(*points, strict=True)))
            else:
                centres = [np.mean([g.position for g in k.targets.values()], axis=0) for k in keys if k.targets]
                travel = (centres[-1] - centres[0]) * [1.0, 0.0, 1.0] if centres else np.zeros(3)
                far = np.linalg.norm(travel) > self.body.config.heading_spread * self.model.leg_length
                whole = float(np.arctan2(travel[0], travel[2])) if far else None
            # the heading's own yaw (radians) of each reference pose, for an unfit one to face as its lender does
            facing = self.model.heading_yaw(self.reference) if self.placed and self.unfit else np.zeros(len(keys))
            self._borrowed, self._lenders = [], []
            for t, y in enumerate(own):
                s = min(fixed, key=lambda s: (abs(s - t), s)) if y is None and fixed else None
                self._lenders.append(s)
                if y is not None:
                    self._borrowed.append(None)
                elif s is not None:
                    self._borrowed.append(own[s] + (facing[s] - facing[t] if t in self.unfit else 0.0))
                else:  # no heading anywhere: a reference pose keeps its own, a neutral stance the rest pose's
                    self._borrowed.append(whole if whole is not None else 0.0 if self.placed else body.rest_yaw)
        return self._borrowed

    def lender(self, t: int) -> int | None:
        """The keyframe whose heading keyframe t's seed takes (``_borrowed_yaws``); None when none lends
        (t turns by its own targets, or by the fit of every keyframe at once)."""
        self._borrowed_yaws()
        return self._lenders[t]

    def _seeds(self, t: int) -> list[np.ndarray]:
        """Seeds of keyframe t's candidates: its own solved seed, then the neighbouring keyframes'
        re-solved for t's targets (so a posture can carry over). They make a drag at t rebuild
        t±1 too (in part: ``_build``), and quality needs them: without them (d) of
        ``scripts/evaluate.py`` measured 4.04 ± 0.05 cm on the second pair against 3.88 ± 0.05 with
        them, and 2.41 ± 0.04 against 2.46 ± 0.07 on the development pair (mean ± standard error over
        12 draws of the reference frames within ±2 frames × 3 search seeds)."""
        key = self.keyframes[t]
        return [self._primary(t), *(self.body.solve_upper(self._primary(s), key) for s in (t - 1, t + 1)
                                    if 0 <= s < len(self.keyframes)), *([self._tilted[t]] if t in self._tilted else [])]

    def _tilt(self, t: int) -> tuple[np.ndarray | None, float]:
        """Keyframe t's tilted seed and its own best miss (file units: its best swivels' worst limb):
        the reference pose (the neutral stance without one) placed on its targets by a 3-D fit
        (``SimplifiedBody.place_tilted``), solved for reach; (None, inf) when the targets fix no such
        fit. Remembered by its inputs (a drag beside t rebuilds t). ``_build`` adds it to the seeds of
        a keyframe whose upright-placed candidates all miss a target, when it meets them all (a body
        lying or upside down: on the bundled clips turned upside down, 8 keyframes each, 2 of 20 runs
        ended out of reach by 170-180 mm without it); a target out of every body's reach leaves the
        set as it was (its closest reach is the upright body's)."""
        key, body = self.keyframes[t], self.body
        pose = self.reference[t] if self.placed else body.stance()
        memo = (pose.tobytes(), targets_key(key), self._floor)
        if memo not in self._tilts:
            if len(self._tilts) > self.body.config.kept:
                self._tilts.clear()
            tilted = body.place_tilted(pose, key)
            seed, best = None, np.inf
            if tilted is not None:
                seed = body.solve_upper(tilted, key)
                best = _best_miss(body.candidates(seed[None], key, floor=self._floor))
            self._tilts[memo] = (seed, best)
        return self._tilts[memo]

    def _build(self, ts: list[int], tilted: bool = False) -> None:
        """Keyframes ``ts``' candidate sets and their balance costs, their new postures' limbs in one
        batch (``SimplifiedBody.candidates_of``). Only postures not met at t before (for the same
        targets and the same own solved seed) are built: after a drag at t±1 this keyframe keeps the postures sampled around
        its other seeds, and builds only those around the moved neighbour's. The limb IK and FK work
        row by row, so a set built in parts equals one built whole but for the last bit numpy's
        vectorised sines and roots give a row by its place in the batch (1e-15, as two fresh builds
        in different memory already differ; the polish starts from a 1e-9 grid, ``refine.canonical``).
        A set whose every posture misses a target by more than ``HierarchyConfig.tilt_miss`` is built
        again with the keyframe's tilted seed when that one meets them all (``_tilt``; ``tilted``: this
        second pass), so whether a keyframe has one depends on its own set alone, as in a fresh generate."""
        if not tilted:
            for t in ts:
                self._tilted.pop(t, None)
        plans = {}
        for t in ts:
            key = self.keyframes[t]
            upper = self.body.upper_candidates(self._seeds(t), key, self.settings.upper,
                                               rng_seed=self.settings.seed + t)
            # a posture's balance is scored against the polygon of the set's first posture (its solved
            # seed, ``support_margins``): rows are remembered for the same targets and the same seed
            memo, known = self._rows[t]
            if memo != (targets_key(key), upper[0].tobytes(), self._floor):
                memo, known = (targets_key(key), upper[0].tobytes(), self._floor), {}
            rows = [u.tobytes() for u in upper]
            plans[t] = (upper, memo, known, rows, sorted({rows.index(r) for r in rows if r not in known}))
        # the support polygon is the first posture's (``support_margins``): it leads each keyframe's batch
        batches = {t: [0, *new] if new[0] != 0 else new for t, (*_, new) in plans.items() if new}
        built = self.body.candidates_of([(plans[t][0][b], self.keyframes[t], self._floor)
                                         for t, b in batches.items()]) \
            if batches else []  # every posture known (the same targets rebuilt)
        for (t, batch), cands in zip(batches.items(), built, strict=True):
            _, _, known, rows, new = plans[t]
            poses = cands.poses({p: v.shape[1] // 2 for p, v in cands.limb_values.items()}, self.body)
            cost = self._balance_cost(poses, t)
            self.rows_built += len(new)
            for j, i in enumerate(new, start=len(batch) - len(new)):
                known[rows[i]] = ({p: v[j] for p, v in cands.limb_values.items()},
                                  {p: e[j] for p, e in cands.limb_error.items()},
                                  cands.reach_excess[j], cands.world_pos[j], cost[j])
        for t, (upper, memo, known, rows, _) in plans.items():
            self._rows[t] = (memo, {r: known[r] for r in rows})
            entries = [known[r] for r in rows]
            self._candidates[t] = Candidates(
                upper, {p: np.stack([e[0][p] for e in entries]) for p in entries[0][0]},
                {p: np.stack([e[1][p] for e in entries]) for p in entries[0][1]},
                np.array([e[2] for e in entries]), np.stack([e[3] for e in entries]))
            self._balance[t] = np.array([e[4] for e in entries])
            self.rebuilt += 1
        if tilted:
            return
        limit = self.body.config.tilt_miss * self.model.leg_length
        for t in ts:
            best = _best_miss(self._candidates[t])
            if best > limit:
                seed, own = self._tilt(t)
                if seed is not None and own <= limit:
                    self._tilted[t] = seed
        if any(t in self._tilted for t in ts):
            self._build([t for t in ts if t in self._tilted], tilted=True)

    def table(self, t: int) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, tuple]]:
        """Between keyframes t and t+1: the upper transition reward (U, U'), each part's
        F_i (U, U'), and each limb's lower reward as (pair rewards (U, K, U', K'), the two
        keyframes' per-candidate terms (U, K) and (U', K')): ``limb_table`` adds them up."""
        if self._tables[t] is None:
            a, b = self.candidates(t), self.candidates(t + 1)
            mu, sigma = self.mu[t], self.sigma[t]
            idx = self.torso_index
            torso = joint_rewards(b.q[None, :, idx] - a.q[:, None, idx], mu[idx], sigma[idx])
            feedback, limbs = {"torso": torso}, {}
            # each keyframe's own terms count once: halves from both tables beside it, whole at the ends
            wa, wb = (1.0 if t == 0 else 0.5), (1.0 if t + 2 == len(self.keyframes) else 0.5)
            for part in LIMBS:
                limbs[part] = (self._limb_pair(part, a, b, t), wa * self._unary(part, a, t),
                               wb * self._unary(part, b, t + 1))
                reward, ea, eb = limbs[part]
                feedback[part] = (reward + ea[:, :, None, None] + eb[None, None]).max(axis=(1, 3))
            total = sum(feedback.values())
            self._tables[t] = (total, feedback, limbs)
        return self._tables[t]

    def limb_table(self, t: int, part: str, u: int, v: int) -> np.ndarray:
        """(K, K') a limb's full lower reward between its candidates at upper candidates u (keyframe t)
        and v (keyframe t+1): R̄_i plus the limb's per-candidate terms."""
        reward, ea, eb = self.table(t)[2][part]
        return reward[u, :, v, :] + ea[u][:, None] + eb[v][None]

    def _limb_pair(self, part: str, a: Candidates, b: Candidates, t: int) -> np.ndarray:
        """R̄_i between limb candidates: (U, K, U', K'). Pairs of candidate rows met in this table
        before (the same limb values, μ and σ) are kept: after a drag at t±1 only the pairs of the
        neighbour's new postures are computed. Each pair's number is its own (``pair_rewards`` works
        element by element), so a table built in parts equals one built whole."""
        idx = self.parts[part]
        va, vb = a.limb_values[part], b.limb_values[part]
        mu, sigma = self.mu[t][idx], self.sigma[t][idx]
        # DOF equal for every swivel (seed angles kept) only depend on the upper pair: score them once
        vary = (np.ptp(va, axis=1).max(0) > 0) | (np.ptp(vb, axis=1).max(0) > 0)

        def pairs(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:  # the rows ra of a against rb of b
            self.pairs_built += len(ra) * len(rb)
            x, y = va[ra], vb[rb]
            same = pair_rewards(x[:, 0, ~vary], y[:, 0, ~vary], mu[~vary], sigma[~vary])
            (U, K, _), (V, L, _) = x.shape, y.shape
            return pair_rewards(x[..., vary].reshape(U * K, -1), y[..., vary].reshape(V * L, -1), mu[vary],
                                sigma[vary]).reshape(U, K, V, L) + same[:, None, :, None]

        rows_a, rows_b = [v.tobytes() for v in va], [v.tobytes() for v in vb]
        memo = (vary.tobytes(), mu.tobytes(), sigma.tobytes())
        last = self._pairs.get((t, part))
        known_a = known_b = {}
        if last is not None and last[0] == memo:
            known_a, known_b = ({r: i for i, r in enumerate(rows)} for rows in last[1:3])
        old_a = np.array([known_a.get(r, -1) for r in rows_a])
        old_b = np.array([known_b.get(r, -1) for r in rows_b])
        kept_a, kept_b = np.flatnonzero(old_a >= 0), np.flatnonzero(old_b >= 0)
        new_a, new_b = np.flatnonzero(old_a < 0), np.flatnonzero(old_b < 0)
        (U, K, _), (V, L, _) = va.shape, vb.shape
        if not len(kept_a) or not len(kept_b):
            out = pairs(np.arange(U), np.arange(V))
        else:
            out = np.empty((U, K, V, L))
            out[np.ix_(kept_a, range(K), kept_b, range(L))] = \
                last[3][np.ix_(old_a[kept_a], range(K), old_b[kept_b], range(L))]
            if len(new_a):
                out[new_a] = pairs(new_a, np.arange(V))
            if len(new_b):
                out[np.ix_(kept_a, range(K), new_b, range(L))] = pairs(kept_a, new_b)
        out.flags.writeable = False  # shared by the table and the next rebuild's rows
        self._pairs[(t, part)] = (memo, rows_a, rows_b, out)
        return out

    def _unary(self, part: str, cands: Candidates, t: int) -> np.ndarray:
        """(U, K) per-candidate limb terms: a steep penalty for missing the target
        by more than the best candidate does (joint limits; squared, in
        ``Settings.miss_unit``, capped), plus the absolute-posture reward around q̂_t (ours)."""
        out = -self.settings.reach_penalty * self._miss(cands.limb_error[part])
        if self.settings.posture_weight and self.reference is not None:
            out = out + self._posture(part, cands.limb_values[part], t)
        return out

    def _miss(self, error: np.ndarray) -> np.ndarray:
        """(U, K) squared limb miss (in ``Settings.miss_unit``) beyond the keyframe's best candidate, capped.

        Relative to the best candidate; a target out of every candidate's reach (by
        ``miss_out_of_reach`` units) gets a low cap, so it does not drag the body away from the
        targets it can meet.
        """
        st = self.settings
        return limb_miss(error, unit=st.miss_unit * self.model.leg_length, cap=st.miss_cap,
                         out_of_reach=st.miss_out_of_reach, cap_out_of_reach=st.miss_cap_out_of_reach)

    def _posture(self, part: str, values: np.ndarray, t: int) -> np.ndarray:
        """Absolute-posture reward of limb candidates (…, K) around q̂_t (ours)."""
        idx = self.parts[part]
        return posture_reward(values, self.reference[t][idx], self.settings.posture_sigma,
                              self.settings.posture_weight)

    # --- solving ---------------------------------------------------------------------

    def node_reward(self, t: int) -> np.ndarray:
        """(U,) per-posture reward: -B_p (plus the torso's posture term, ours)."""
        self.candidates(t)
        reward = -self._balance[t]
        if self.settings.posture_weight and self.reference is not None:
            idx = self.parts["torso"]
            reward = reward + posture_reward(self._candidates[t].q[:, idx], self.reference[t][idx],
                                             self.settings.posture_sigma, self.settings.posture_weight)
        return reward

    def solve(self) -> Solution:
        nodes = [self.node_reward(t) for t in range(len(self.keyframes))]
        edges = [self.table(t)[0] for t in range(len(self.keyframes) - 1)]
        if self.settings.solver == "dp":
            path, _ = value_iteration(nodes, edges, self.settings.tie_tolerance)
        elif self.settings.solver == "qlearning":
            st = self.settings
            path = q_learning(nodes, edges, episodes=st.qlearning_episodes, seed=st.seed, alpha=st.qlearning_alpha,
                              epsilon=st.qlearning_epsilon, decay=st.qlearning_decay)
        else:
            raise ValueError(f"unknown solver {self.settings.solver!r} (expected dp or qlearning)")
        self._last = (nodes, edges)
        self._chain = chain_values(nodes, edges)
        self._completed: dict[tuple, Solution] = {}
        best = self._complete(path, nodes)
        if self.settings.solver == "dp":
            # the upper chain scores limbs optimistically (best swivel pair per transition); the best
            # sequences through each keyframe's top postures, with exact limb chains, may do better
            tie = self.settings.tie_tolerance * max(1.0, abs(best.value))
            # a completion scores at most its upper chain's value (exact limb chains <= the best swivel
            # pair per transition), so one whose chain value cannot beat the best is never completed;
            # ``slack`` covers the two sums' rounding
            slack = 1e-12 * max(1.0, abs(best.value))
            forward, backward = self._chain
            for t in range(len(nodes)):
                chain = forward[t] + backward[t] - nodes[t]
                for u in ranked(chain, self.settings.k_best, self.settings.tie_tolerance):
                    if chain[u] < best.value + tie - slack:
                        continue
                    other = self._completion(t, u)
                    if other.value > best.value + tie:
                        best = other
        self.best = best
        return best

    def _complete(self, path: np.ndarray, nodes: list[np.ndarray]) -> Solution:
        """Solve each limb's chain for the chosen postures and assemble the poses."""
        T = len(path)
        cands = [self.candidates(t) for t in range(T)]
        limbs, value = {}, float(sum(nodes[t][path[t]] for t in range(T)))
        for t in range(T - 1):
            idx = self.torso_index
            value += float(joint_rewards(cands[t + 1].q[path[t + 1], idx] - cands[t].q[path[t], idx],
                                         self.mu[t][idx], self.sigma[t][idx]))
        tables = {part: [self.limb_table(t, part, path[t], path[t + 1]) for t in range(T - 1)] for part in LIMBS}
        for part, choice in zip(LIMBS, chains_optimum([tables[p] for p in LIMBS], self.settings.tie_tolerance),
                                strict=True):
            limbs[part] = choice
            value += float(sum(tables[part][t][choice[t], choice[t + 1]] for t in range(T - 1)))
        q = np.stack([cands[t].pose(path[t], {p: limbs[p][t] for p in LIMBS}, self.body) for t in range(T)])
        return Solution(q, np.asarray(path), limbs, value, np.array([self._balance[t][path[t]] for t in range(T)]))

    def terms(self, solution: Solution) -> dict[str, float]:
        """The objective of ``solution`` term by term, recomputed from its poses with ``reward``'s
        functions (their sum is ``solution.value``): ``balance`` (−Σ B_p, weighted), ``torso`` and
        each limb (Σ R̄_i), ``posture`` (the absolute-posture terms, ours) and ``reach`` (the
        penalty of limb candidates that joint limits keep off their targets)."""
        st, q, T = self.settings, solution.q, len(solution.q)
        out = {"balance": -float(sum(self._balance[t][solution.upper[t]] for t in range(T))),
               "posture": 0.0, "reach": 0.0}
        parts = {"torso": self.torso_index, **{part: self.parts[part] for part in LIMBS}}
        for part, r in part_rewards(q[1:] - q[:-1], self.mu, self.sigma, parts).items():
            out[part] = float(r.sum())
        for t in range(T):
            cands = self.candidates(t)
            if st.posture_weight and self.reference is not None:
                for part in ("torso", *LIMBS):
                    idx = self.parts[part]
                    out["posture"] += float(posture_reward(q[t, idx], self.reference[t][idx], st.posture_sigma,
                                                           st.posture_weight))
            for part in LIMBS:
                error = cands.limb_error[part]
                out["reach"] -= st.reach_penalty * float(self._miss(error)[solution.upper[t], solution.limbs[part][t]])
        return out

    def _through(self, t: int, k: int) -> list[Solution]:
        """Completed best sequences through the k best upper candidates at keyframe ``t`` (cached)."""
        nodes, _ = self._last
        forward, backward = self._chain
        return [self._completion(t, u)
                for u in ranked(forward[t] + backward[t] - nodes[t], k, self.settings.tie_tolerance)]

    def _completion(self, t: int, u: int) -> Solution:
        """The best sequence through upper candidate ``u`` at keyframe ``t``, its limb chains solved (cached)."""
        nodes, edges = self._last
        forward, backward = self._chain
        path = best_path_through(edges, t, u, forward, backward, self.settings.tie_tolerance)
        if tuple(path) not in self._completed:
            self._completed[tuple(path)] = self._complete(path, nodes)
        return self._completed[tuple(path)]

    def alternatives(self, t: int, k: int | None = None) -> list[Solution]:
        """Up to k solutions with distinct postures at keyframe ``t`` (after ``solve``): the solution
        first, then the others best first.

        Each is the best sequence found through one of the top upper
        candidates at ``t``, so browsing alternatives at one keyframe keeps the
        rest of the motion as good as it can be. The solution is the best of
        the completions through every keyframe's top ``k_best``; a larger
        ``k`` looks further down the upper chain's (optimistic) ranking and
        may find one that scores a little higher.
        """
        k = k or self.settings.k_best
        found = {int(self.best.upper[t]): self.best}
        tie = self.settings.tie_tolerance
        through = self._through(t, k + 1)
        for i in ranked([s.value for s in through], len(through), tie):
            found.setdefault(int(through[i].upper[t]), through[i])
        rest = [s for u, s in found.items() if u != int(self.best.upper[t])]
        return [self.best, *(rest[i] for i in ranked([s.value for s in rest], len(rest), tie))][:k]


def support_margins(model: BodyModel, poses: np.ndarray, keyframe: Keyframe, load: dict | None = None,
                    fk: tuple[np.ndarray, np.ndarray] | None = None, com: np.ndarray | None = None,
                    floor: dict[str, float] | None = None, each: bool = False) -> np.ndarray:
    """(U,) signed distance (file units, positive inside) of each pose's CoM from the support polygon.

    The support polygon is the convex hull, in the ground plane, of the
    contact points of the supporting feet (``supporting_feet``: targets on
    the ground, or within toe reach of it) of the first pose (the feet sit on their targets in every
    candidate): all of a planted foot's, the ball and toe points (``TOE_POINTS``) of a foot on its
    toes. No supporting foot: +inf (nothing to balance on, no term).
    ``load``: a carried load at the hands (see ``balance.centre_of_mass``);
    ``fk``: the poses' world rotations and positions, and ``com`` their centres of mass
    (``balance.centre_of_mass`` with ``load``), if already computed. ``floor``: feet without a target ->
    the floor under them (``hierarchy.floor_level``); such a foot that rests on it (``on_the_floor``)
    supports too, on its points within the foot contact tolerance of it: in the first pose, or with
    ``each`` in each pose (the search's candidates, whose free feet lie apart; the polish keeps one
    support for the poses of a step).
    """
    feet = supporting_feet(model, keyframe)
    if not feet and not floor:
        return np.full(len(poses), np.inf)
    rot, pos = model.forward(poses, full=False) if fk is None else fk
    points = balance.foot_contact_points(model, pos if each and floor else pos[:1], rot if each and floor else rot[:1])
    planted = planted_feet(model, keyframe)
    fixed = [points[0][FEET.index(f)][slice(None) if f in planted else TOE_POINTS] for f in feet]
    tolerance, buffer = balance.default_tolerance(model), balance.default_buffer(model)
    com = balance.centre_of_mass(model, pos, rot, load=load) if com is None else com

    def margins(own: np.ndarray, where: np.ndarray) -> np.ndarray:  # the support with the free feet of pose ``own``
        chosen = fixed + [own[FEET.index(f)][own[FEET.index(f)][:, 1] <= floor[f] + tolerance]
                          for f in on_the_floor(model, own, floor)]
        if not chosen:
            return np.full(len(where), np.inf)
        return np.atleast_1d(balance.support_margin(where, _support_polygon(np.concatenate(chosen), buffer)))

    if each and floor:
        return np.concatenate([margins(points[i], com[i:i + 1]) for i in range(len(poses))])
    return margins(points[0], com)


def on_the_floor(model: BodyModel, points: np.ndarray, floor: dict[str, float] | None) -> list[str]:
    """The feet of ``floor`` (feet without a target -> the floor under them, ``hierarchy.floor_level``)
    whose lowest contact point (``points``: ``balance.foot_contact_points`` of one pose, (2, 6, 3)) lies
    within the foot contact tolerance of their floor: they bear weight (``support_margins``)."""
    tolerance = balance.default_tolerance(model)
    return [f for f, level in (floor or {}).items() if points[FEET.index(f)][:, 1].min() <= level + tolerance]


#: the contact points (``balance.FOOT_POINT_NAMES``) a foot on its toes stands on: toe joint, toe tip, ball
TOE_POINTS = [balance.FOOT_POINT_NAMES.index(n) for n in ("toe", "toe_tip", "ball_medial", "ball_lateral")]
_POLYGONS: dict[bytes, np.ndarray] = {}


def _support_polygon(points: np.ndarray, buffer: float) -> np.ndarray:
    """``balance.support_polygon`` of the supporting feet's contact points (K, 3), remembered by
    its inputs: the polish evaluates its residuals and then their Jacobian at the same pose, so every
    hull (qhull, about 1 ms for these few points) would be computed twice."""
    key = points.tobytes() + np.float64(buffer).tobytes()
    if key not in _POLYGONS:
        if len(_POLYGONS) > 256:
            _POLYGONS.clear()
        polygon = balance.support_polygon([points], None, np.inf, buffer=buffer)
        polygon.flags.writeable = False
        _POLYGONS[key] = polygon
    return _POLYGONS[key]


def balance_terms(model: BodyModel, poses: np.ndarray, keyframe: Keyframe, scale: float,
                  load: dict | None = None, floor: dict[str, float] | None = None) -> np.ndarray:
    """(U,) B_p of candidate poses: softplus of the CoM's distance outside the support polygon,
    in units of ``scale`` leg lengths (about 0 well inside, growing linearly outside); 0 with no
    supporting foot (``support_margins`` +inf: nothing to balance on, no term).
    ``load``: a carried load at the hands, ``{"mass": kg, "body_mass": kg}``; ``floor``: the feet
    without a target -> the floor under them (a free foot resting on it supports its own pose)."""
    margin = support_margins(model, poses, keyframe, load, floor=floor, each=True)
    return np.where(np.isinf(margin), 0.0, balance_cost(np.where(np.isinf(margin), 0.0, margin),
                                                                 scale * model.leg_length))


def first_max(values: np.ndarray, tie: float = Settings.tie_tolerance) -> int:
    """Index of the maximum of ``values`` (1-D); among values within ``tie`` (relative to the
    maximum's magnitude, at least 1) of it, the first. Rounding noise (a cached table summed in
    another order, BLAS threads) cannot then decide between postures of equal value."""
    values = np.asarray(values, float)
    best = values.max()
    return int(np.argmax(values >= best - tie * max(1.0, abs(best))))


def ranked(values: np.ndarray, k: int, tie: float = Settings.tie_tolerance) -> list[int]:
    """The indices of the ``k`` largest ``values`` (1-D), best first, ties (``first_max``) to the first."""
    rest = np.asarray(values, float).copy()
    out = []
    for _ in range(min(k, len(rest))):
        out.append(first_max(rest, tie))
        rest[out[-1]] = -np.inf
    return out


def value_iteration(nodes: list[np.ndarray], edges: list[np.ndarray],
                    tie: float = Settings.tie_tolerance) -> tuple[np.ndarray, float]:
    """Exact optimum of a chain: max over paths of Σ nodes[t][u_t] + Σ edges[t][u_t, u_{t+1}]
    (ties, within ``tie`` relative, to the first posture: ``first_max``)."""
    backward = _backward_values(nodes, edges)
    path = [first_max(backward[0], tie)]
    for t in range(len(edges)):
        path.append(first_max(edges[t][path[-1]] + backward[t + 1], tie))
    return np.array(path), float(backward[0][path[0]])


def chains_optimum(chains: list[list[np.ndarray]], tie: float = Settings.tie_tolerance) -> list[np.ndarray]:
    """``value_iteration``'s path of each of several chains with zero node values, solved together:
    ``chains`` [c][t] the (K_t, K_t+1) edges of chain c (the limbs' swivel tables along one upper
    path, each limb its own sizes), their steps batched over the chains (-inf pads the smaller
    ones, so every value and tie is as one chain alone would give it)."""
    T = len(chains[0]) + 1
    if T == 1:
        return [np.zeros(1, int) for _ in chains]
    sizes = [[*(e.shape[0] for e in c), c[-1].shape[1]] for c in chains]
    k = max(max(s) for s in sizes)
    edges = np.full((T - 1, len(chains), k, k), -np.inf)
    for c, chain in enumerate(chains):
        for t, e in enumerate(chain):
            edges[t, c, :e.shape[0], :e.shape[1]] = e
    nodes = np.full((T, len(chains), k), -np.inf)
    for c, size in enumerate(sizes):
        for t, n in enumerate(size):
            nodes[t, c, :n] = 0.0
    backward = [None] * T
    backward[-1] = nodes[-1]
    for t in range(T - 2, -1, -1):
        backward[t] = nodes[t] + np.max(edges[t] + backward[t + 1][:, None, :], axis=2)

    def firsts(values: np.ndarray) -> np.ndarray:  # ``first_max`` of each row
        best = values.max(axis=1)
        return np.argmax(values >= (best - tie * np.maximum(1.0, np.abs(best)))[:, None], axis=1)

    rows = np.arange(len(chains))
    path = [firsts(backward[0])]
    for t in range(T - 1):
        path.append(firsts(edges[t][rows, path[-1]] + backward[t + 1]))
    return list(np.stack(path, axis=1))


def _backward_values(nodes, edges) -> list[np.ndarray]:
    """The best suffix value from each posture u, u included."""
    T = len(nodes)
    backward = [None] * T
    backward[-1] = nodes[-1].astype(float)
    for t in range(T - 2, -1, -1):
        backward[t] = nodes[t] + np.max(edges[t] + backward[t + 1][None], axis=1)
    return backward


def chain_values(nodes, edges) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Forward (best prefix ending at u) and backward (best suffix from u) values, both including u."""
    T = len(nodes)
    backward = _backward_values(nodes, edges)
    forward = [nodes[0].astype(float)]
    for t in range(1, T):
        forward.append(nodes[t] + np.max(forward[-1][:, None] + edges[t - 1], axis=0))
    return forward, backward


def best_path_through(edges, t: int, u: int, forward, backward, tie: float = Settings.tie_tolerance) -> np.ndarray:
    """The best path visiting posture ``u`` at keyframe ``t`` (ties as ``value_iteration``)."""
    path = [u]
    for s in range(t, 0, -1):
        path.insert(0, first_max(forward[s - 1] + edges[s - 1][:, path[0]], tie))
    for s in range(t, len(edges)):
        path.append(first_max(edges[s][path[-1]] + backward[s + 1], tie))
    return np.array(path)


def q_learning(nodes: list[np.ndarray], edges: list[np.ndarray], *, episodes: int = Settings.qlearning_episodes,
               seed: int = Settings.seed, alpha: float = Settings.qlearning_alpha,
               epsilon: float = Settings.qlearning_epsilon, decay: float = Settings.qlearning_decay) -> np.ndarray:
    """Tabular Q-learning on the chain (the paper's learner); returns the greedy path.

    Episodes walk the keyframes from a virtual start state, choosing the next
    posture ε-greedily; ``Q[t][u, u']`` learns the return of moving from
    posture u at keyframe t to u' at t+1. The chain is deterministic, so with
    enough episodes the greedy policy reaches the value-iteration optimum
    (``alpha`` = 1 is exact for a deterministic chain; ε decays linearly
    from ``epsilon`` by ``decay`` of it; defaults: ``config.Settings``).
    """
    rng = np.random.default_rng(seed)
    T = len(nodes)
    start = np.zeros(len(nodes[0]))
    q = [np.zeros_like(e, dtype=float) for e in edges]
    for episode in range(episodes):
        eps = epsilon * (1 - decay * episode / episodes)
        u = int(rng.integers(len(start))) if rng.random() < eps else int(np.argmax(start))
        start[u] += alpha * (nodes[0][u] + (q[0][u].max() if T > 1 else 0.0) - start[u])
        for t in range(T - 1):
            row = q[t][u]
            v = int(rng.integers(len(row))) if rng.random() < eps else int(np.argmax(row))
            future = q[t + 1][v].max() if t + 1 < T - 1 else 0.0
            row[v] += alpha * (edges[t][u, v] + nodes[t + 1][v] + future - row[v])
            u = v
    path = [int(np.argmax(start))]
    for t in range(T - 1):
        path.append(int(np.argmax(q[t][path[-1]])))
    return np.array(path)


def path_value(nodes, edges, path) -> float:
    """Σ nodes + Σ edges along ``path``."""
    return float(sum(nodes[t][u] for t, u in enumerate(path))
                 + sum(edges[t][path[t], path[t + 1]] for t in range(len(edges))))
