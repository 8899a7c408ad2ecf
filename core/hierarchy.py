"""The simplified body (paper §2): five variable-length axes over the model.

Upper level: a *simplified posture* is the root position and orientation and
the torso's bend (flex, lateral bend, twist spread over the spine and chest
joints). Given it, each targeted limb's axis (shoulder to wrist, hip to
ankle) is fixed by its target; it is reachable when its length lies between
the limb's folded and straight lengths (its *reachable shell*).

Upper candidates that guarantee reach (ours; METHOD.md "A sketch of the
search"). Per keyframe:

1. seeds: the reference pose q̂_t placed on the targets (``place``: the
   yaw and shift that best fit its hands and feet), or, for μ = 0 and
   without a reference, the neutral stance placed on them (``neutral``);
   plus the neighbouring keyframes' solved seeds; and, where no candidate
   of these upright placements meets every target (a body lying or upside
   down), the same pose placed by a 3-D fit (``place_tilted``;
   ``search.Search._build``);
2. each seed is *solved* (``solve_upper``): the least change of the 9
   upper parameters (root offset and pelvis turn in the body's heading
   frame, torso flex/bend/twist within their limits) that puts every
   held axis inside its shell, a small ``least_squares`` problem on the
   trunk's own kinematics (``Trunk``: the limb roots as functions of the 9
   parameters, exact, one batched rotation). A target provably out of
   reach of another (farther from it than both straight limbs and the
   farthest their limb roots can be apart) is *released* first
   (``released``): held, it would only drag the others out of reach; its
   limb still points at it and ``refine`` finds its closest reach;
3. candidates are sampled around the solved seeds (scrambled Sobol, in each
   seed's heading frame, so turning the problem about the vertical turns
   its candidates), keeping the reachable ones.

The search still chooses among them by the paper's rewards; this stage only
guarantees that good candidates exist: wherever the whole body can reach,
some candidates reach with every limb.

Lower level: a limb's joints follow in closed form from its axis and a
*swivel* angle of the elbow/knee about the axis (two-bone IK): the upper
segment points at the elbow, the hinge bends to the target, the hand/foot
takes its target direction or keeps its seed angles. Swivel 0 is the
seed's own limb: its bending direction, straight limbs included (read from
the upper link's frame there), turned with the axis by the least rotation. A few passes re-aim at
the target corrected by what the rig's own links left (a hinge whose link is
not square to its axis). Targets are therefore met by construction wherever
reachable and within the joint limits.

This stage builds candidate postures; it does not score or choose them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from . import balance
from .config import HIERARCHY, HierarchyConfig, Settings
from .model import LIMB_SEGMENTS, SIDES, BodyModel, hinge_axis
from .reward import part_dofs, wrap
from .rotations import about_vertical, frame, from_rotvec, least_turn, normalize
from .sobol import sobol
from .targets import Keyframe, targets_key

#: limb part -> (effector, upper role, lower role, end role) (``model.LIMB_SEGMENTS``: the effector is
#: the end role); the remaining roles keep their seed angles
LIMBS = {f"{side}_{limb}": (f"{side}_{end}", f"{side}_{upper}", f"{side}_{lower}", f"{side}_{end}")
         for limb, (upper, lower, end) in LIMB_SEGMENTS.items() for side in SIDES}
#: the feet, in ``balance.foot_contact_points``' order
FEET = ("left_foot", "right_foot")
#: upper-level parameters: root offset in the body's heading frame (3, leg lengths), a turn of the pelvis
#: about the heading frame's axes (3: pitch about left, yaw about up, roll about forward; radians) and the
#: torso's flex/bend/twist (3, radians, spread over the spine and chest joints)
UPPER_DIM = 9


@dataclass
class Candidates:
    """Candidate postures of one keyframe.

    Attributes:
        q: (U, D) full-body DOF of each upper candidate, limbs at their seed angles.
        limb_values: part -> (U, K, d) the part's DOF for each swivel candidate.
        limb_error: part -> (U, K) effector distance left by joint limits (file units; with the rig's
            own limits, ``rig_clamp``); of a foot without a target, its depth below the floor (and, on a
            body standing on free feet alone, the lower one's hover, ``candidates``).
        reach_excess: (U,) how far (file units) the most overstretched held target
            (``SimplifiedBody.shells``) lies beyond reach (<= 0: all reachable).
        world_pos: (U, J, 3) FK positions of ``q``.
    """

    q: np.ndarray
    limb_values: dict[str, np.ndarray]
    limb_error: dict[str, np.ndarray]
    reach_excess: np.ndarray
    world_pos: np.ndarray

    def pose(self, u: int, choice: dict[str, int], body: SimplifiedBody) -> np.ndarray:
        """(D,) full-body DOF of upper candidate ``u`` with limb candidates ``choice``."""
        q = self.q[u].copy()
        for part, k in choice.items():
            q[body.part_index[part]] = self.limb_values[part][u, k]
        return q

    def poses(self, choice: dict[str, int], body: SimplifiedBody) -> np.ndarray:
        """(U, D) every upper candidate with the same limb candidate index per part."""
        q = self.q.copy()
        for part, k in choice.items():
            q[:, body.part_index[part]] = self.limb_values[part][:, k]
        return q


class SimplifiedBody:
    """The five-part simplified model over a BodyModel.

    Args:
        model: the character.
        swivels: swivel candidates per targeted limb (K).
        config: the numbers (``config.HierarchyConfig``).

    Attributes:
        upper_range: (9,) half-ranges of the upper parameters (``HierarchyConfig.upper_range``).
        swivel_range: half-range (radians) of swivels around the seed's own.
    """

    def __init__(self, model: BodyModel, *, swivels: int = Settings.swivels,
                 config: HierarchyConfig = HIERARCHY):
        self.model = model
        self.swivels = swivels
        self.config = config
        self.upper_range = config.upper_range
        self.swivel_range = np.radians(config.swivel_range)
        self.part_index = part_dofs(model)
        self.torso_roles = [r for r in ("spine", "chest") if r in model.joint]
        self.lengths = {p: (model.rest_length(up, lo), model.rest_length(lo, end))
                        for p, (_, up, lo, end) in LIMBS.items()}
        # per limb: the roles the rig limits (``BodyModel.limits``) that carry its effector, each with its
        # rest distance to the effector and its DOF's places in the limb's own vector (None: above the limb)
        sk, ix = model.skeleton, {p: list(i) for p, i in self.part_index.items()}
        self._limited = {part: [(r, model.rest_length(r, effector),
                                 [ix[part].index(i) for i in range(model.slices[r].start, model.slices[r].stop)]
                                 if model.slices[r].start in ix[part] else None)
                                for r in model.limits if sk.is_ancestor(model.joint[r], model.joint[effector])]
                         for part, (effector, *_) in LIMBS.items()}
        # the farthest two limb roots can be apart: only the joints the model turns move, so each limb
        # root and the turning joints above it form a chain of rigid links (``_root_span``)
        sk, pos, turning = model.skeleton, model.rest_world_pos, set(model.joint.values())
        chains = {}
        for p in LIMBS:
            points, lengths = [model.joint[LIMBS[p][1]]], [0.0]
            for a in sk.ancestors(points[0]):
                if a in turning:
                    lengths.append(lengths[-1] + float(np.linalg.norm(pos[a] - pos[points[-1]])))
                    points.append(a)
            chains[p] = points, lengths
        self.root_span = {(p, o): _root_span(chains[p], chains[o], pos) for p in LIMBS for o in LIMBS}
        self._trunks: dict[bytes, Trunk] = {}
        self._solved: dict[tuple, np.ndarray] = {}  # (seed, targets) -> ``solve_upper``'s posture

    def trunk(self, seed: np.ndarray) -> Trunk:
        """``Trunk(self, seed)``, remembered by the seed: after a drag the keyframes beside the moved
        one sample around their unchanged seeds again."""
        memo = seed.tobytes()
        if memo not in self._trunks:
            if len(self._trunks) > self.config.kept:
                self._trunks.clear()
            self._trunks[memo] = Trunk(self, seed.copy())  # a copy: the caller may change its array
        return self._trunks[memo]

    # --- upper level ---------------------------------------------------------------

    def apply_upper(self, seed: np.ndarray, params: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """(N, D) postures: ``seed`` (D,) moved by upper parameters (N, 9), clipped to limits; or, with
        ``which`` (N,), seeds (S, D), row n moving ``seed[which[n]]``.

        The root offset and the pelvis turn are taken in the seed's heading
        frame, so turning a problem about the vertical turns its candidates.
        """
        m = self.model
        seeds = np.atleast_2d(seed)
        which = np.zeros(len(params), int) if which is None else which
        pelvis = m.slices["pelvis"]
        heading, pelvis_frame = m.heading(seeds)[which], m.compose("pelvis", seeds[:, pelvis])[which]
        q = seeds[which]
        q[:, :3] += np.einsum("nij,nj->ni", heading, params[:, :3]) * m.leg_length
        turn = heading @ from_rotvec(params[:, 3:6]) @ np.swapaxes(heading, 1, 2)
        q[:, pelvis] = m.decompose("pelvis", turn @ pelvis_frame)
        for r in self.torso_roles:
            q[:, m.slices[r]] += params[:, 6:9] / len(self.torso_roles)
        return np.clip(q, m.lower, m.upper)

    def shells(self, keyframe: Keyframe) -> list[tuple[str, np.ndarray, float, float]]:
        """Per targeted limb the upper level holds (``released`` leaves out the rest):
        (part, target position, folded length, straight length), file units."""
        targeted = self._targeted_shells(keyframe)
        released = self.released(keyframe, targeted)
        return [s for s in targeted if s[0] not in released]

    def _targeted_shells(self, keyframe: Keyframe) -> list[tuple[str, np.ndarray, float, float]]:
        out = []
        for part, (effector, _, lower, _) in LIMBS.items():
            target = keyframe.targets.get(effector)
            if target is not None:
                a, b = self.lengths[part]
                bent = self.model.upper[self.model.slices[lower]][0]
                folded = np.sqrt(a * a + b * b - 2 * a * b * np.cos(np.pi - bent))
                out.append((part, target.position, folded, a + b))
        return out

    def released(self, keyframe: Keyframe, targeted=None) -> set[str]:
        """The targeted limbs the upper level leaves out because their targets are provably out of
        reach of another held target (so they never drag the others out of reach; the limb IK still
        points them at their targets, and ``refine`` finds their closest reach).

        Two targets are out of reach of each other when they lie farther apart than their two
        straight limbs plus the farthest their limb roots can be apart (``root_span``): no posture
        can beat that. The check is pairwise, so it proves only what it releases: three targets
        fine in pairs may still be out of reach together, and are left to ``solve_upper``. Held
        are the most limbs with no such pair among them; among those, the most planted feet
        (the footing), then the set with the most room (the least total pair excess).
        """
        targeted = self._targeted_shells(keyframe) if targeted is None else targeted
        tolerance = 1e-9 * self.model.leg_length  # a pair exactly at the bound is reachable
        excess = {(a, b): float(np.linalg.norm(ga - gb)) - sa - sb - self.root_span[a, b]
                  for (a, ga, _, sa), (b, gb, _, sb) in combinations(targeted, 2)}
        parts = [s[0] for s in targeted]
        support = planted_feet(self.model, keyframe)
        held = max((keep for n in range(len(parts), 0, -1) for keep in combinations(parts, n)
                    if all(excess[pair] <= tolerance for pair in combinations(keep, 2))),
                   key=lambda keep: (len(keep), sum(LIMBS[p][0] in support for p in keep),
                                     -sum(excess[pair] for pair in combinations(keep, 2))), default=())
        return set(parts) - set(held)

    def reach(self, q: np.ndarray, keyframe: Keyframe, pos: np.ndarray | None = None,
              per_target: bool = False) -> np.ndarray:
        """How far (file units) held targets (``shells``) lie outside their limbs' reachable shells
        (<= 0: reachable).

        A limb reaches what lies between its folded (hinge at its limit) and
        straight lengths from its root (shoulder or hip). Returns (N,) the
        worst over held targets, or (N, E) per held effector, in ``shells``'
        order, with ``per_target``; ``pos``: the postures' FK positions, if computed.
        """
        pos = self.model.forward(q, full=False)[1] if pos is None else pos
        shells = self.shells(keyframe)
        roots = {LIMBS[part][1]: pos[:, self.model.joint[LIMBS[part][1]]] for part, *_ in shells}
        excess = shell_excess(roots, shells, len(q))
        return excess if per_target else excess.max(axis=1)

    def solve_upper(self, seed: np.ndarray, keyframe: Keyframe) -> np.ndarray:
        """The simplified posture nearest ``seed`` (D,) whose held limb axes (``shells``) all lie inside
        their reachable shells with ``HierarchyConfig.solve_margin`` (a fraction of each limb's
        straight length); ``seed`` itself when every target is already within reach. The seed's joints
        the rig limits are first turned into its ranges (``BodyModel.into_limits``).

        A small continuous problem (``scipy.optimize.least_squares``, 9
        parameters, one residual per targeted limb, in ``solve_unit``): each
        axis keeps its length clipped into its shell, so a limb already
        inside stays as it is and one outside comes to the shell's edge. The
        root moves in the heading frame, the pelvis turns, the torso bends
        within its limits; the limbs are left to two-bone IK. The problem is
        underdetermined (9 parameters, at most 4 residuals): a small residual
        for moving (``solve_stay``, in ``upper_range``) makes the nearest
        solution the one, so it does not depend on the last bits of the
        solver's arithmetic (it did, by 2.6e-9, with the choice along the
        solutions left to Levenberg-Marquardt's damping). Only the limb roots
        (shoulders, hips) move with these parameters, so the residuals use the
        trunk's own kinematics (``Trunk``), not a whole-body FK. Released
        targets (``released``) are left out; a held one no posture brings
        within reach ends as close as the others allow, and the result is
        returned all the same.

        Remembered by its inputs (the seed and ``targets.targets_key``), so its callers share it: the
        reference frames' pose fit (``reference.refine_by_pose``) solves each frame near a keyframe's,
        the search its seeds and its neighbours' seeds carried over, and a drag solves again only what
        it moved.
        """
        memo = (seed.tobytes(), targets_key(keyframe))
        if memo not in self._solved:
            if len(self._solved) > self.config.kept:
                self._solved.clear()
            self._solved[memo] = self._solve_upper(seed, keyframe)
        return self._solved[memo].copy()  # a copy: the caller may change its array

    def _solve_upper(self, seed: np.ndarray, keyframe: Keyframe) -> np.ndarray:
        seed = self.model.into_limits(seed, self.config.limit_rounds)  # inside the rig's own limits
        shells = self.shells(keyframe)
        if not shells:
            return seed.copy()
        trunk = self.trunk(seed)
        goal = np.array([g for _, g, _, _ in shells])
        roots = [trunk.index[LIMBS[p][1]] for p, *_ in shells]
        c, upper_range = self.config, self.upper_range
        unit = c.solve_unit * self.model.leg_length

        def lengths(params: np.ndarray) -> np.ndarray:
            return np.linalg.norm(goal - trunk.roots(params)[:, roots], axis=-1)

        if self._trunk_reach(trunk, np.zeros((1, UPPER_DIM)), shells)[0] <= 0:
            return seed.copy()  # every target already reachable: the seed is kept as it is
        folded, straight = np.array([f for _, _, f, _ in shells]), np.array([s for *_, s in shells])
        wanted = np.clip(lengths(np.zeros((1, UPPER_DIM)))[0], folded + c.solve_margin * straight,
                         (1 - c.solve_margin) * straight)

        lower, upper = trunk.bounds()

        def residuals(params: np.ndarray) -> np.ndarray:
            # the torso's limits as a steep penalty (Levenberg-Marquardt takes no bounds); 1 per
            # 0.1 % of an upper range past a limit
            over = (np.maximum(params - upper, 0) + np.maximum(lower - params, 0)) / (1e-3 * upper_range)
            stay = c.solve_stay * params / upper_range  # the nearest of the many solutions, well determined
            return np.concatenate([(lengths(params) - wanted) / unit, over, stay], axis=1)

        def jacobian(x: np.ndarray) -> np.ndarray:
            h = c.fd_step
            r = residuals(np.vstack([x, x + h * np.eye(UPPER_DIM)]))
            return ((r[1:] - r[0]) / h).T

        fit = least_squares(lambda x: residuals(x[None])[0], np.zeros(UPPER_DIM), jac=jacobian, method="lm",
                            x_scale=upper_range, max_nfev=c.solve_max_nfev)
        return self.apply_upper(seed, fit.x[None])[0]

    def upper_candidates(self, seeds: list[np.ndarray], keyframe: Keyframe, count: int, *,
                         rng_seed: int = 0) -> np.ndarray:
        """(U, D) reachable simplified postures: the (solved) ``seeds`` first, then samples around them.

        Scrambled Sobol samples of the upper parameters around each seed in
        turn, in its heading frame: half of them within ``sample_range *
        upper_range`` (close to the seeds), the rest within the whole
        ``upper_range`` (so balance or the rewards can still pull away).
        Only postures whose held axes are all reachable are kept (if too
        few are, the least overstretched fill up). Seeds closer than 1e-9 to
        an earlier one are dropped.
        """
        distinct = []
        for s in seeds:
            if all(np.abs(s - d).max() > 1e-9 for d in distinct):
                distinct.append(s)
        distinct = distinct[:count]
        n_samples = count - len(distinct)
        if n_samples <= 0:
            return np.stack(distinct)
        points = int(np.ceil(np.log2(self.config.sobol_oversampling * n_samples + 1)))
        unit = sobol(UPPER_DIM, points, rng_seed) * 2 - 1
        out = [np.stack(distinct)]
        trunks = [self.trunk(s) for s in distinct]
        shells = self.shells(keyframe)
        for half, n in ((unit[: len(unit) // 2] * self.config.sample_range, n_samples - n_samples // 2),
                        (unit[len(unit) // 2:], n_samples // 2)):
            # each seed's share, kept within the torso's limits (so the trunk's reach is the posture's)
            per_seed = [np.clip(p, *tr.bounds()) for p, tr in
                        zip(np.array_split(half * self.upper_range, len(distinct)), trunks, strict=True)]
            excess = np.concatenate([self._trunk_reach(tr, p, shells) for tr, p in zip(trunks, per_seed, strict=True)])
            # round robin over the seeds, each in Sobol order; reachable first, then least overstretched
            order = np.concatenate([np.arange(len(p)) for p in per_seed]).argsort(kind="stable")
            keep = order[np.argsort(np.where(excess[order] <= 0, -1.0, excess[order]), kind="stable")[:n]]
            seed_of = np.repeat(np.arange(len(distinct)), [len(p) for p in per_seed])
            out.append(self.apply_upper(np.stack(distinct), np.concatenate(per_seed)[keep], seed_of[keep]))
        return np.concatenate(out)

    @staticmethod
    def _trunk_reach(trunk: Trunk, params: np.ndarray, shells) -> np.ndarray:
        """(N,) ``reach`` of the postures ``params`` (N, 9) move ``trunk``'s seed to, from the limb roots alone."""
        roots = trunk.roots(params)
        return shell_excess({r: roots[:, i] for r, i in trunk.index.items()}, shells, len(params)).max(axis=1)

    def stance(self) -> np.ndarray:
        """(D,) the neutral stance (``HierarchyConfig.neutral_stance``) at the origin, facing its rest heading."""
        m = self.model
        q = np.zeros(m.dof)
        for name, value in self.config.neutral_stance:
            for side in ("left", "right"):
                dof = f"{side}_{name}"
                if dof in m.dof_names:
                    q[m.dof_names.index(dof)] = np.radians(value)
        return np.clip(q, m.lower, m.upper)

    @functools.cached_property
    def rest_yaw(self) -> float:
        """The heading (radians about the vertical, as ``BodyModel.heading_yaw``) the character's rest pose
        faces: a neutral stance faces so where neither its targets nor the keyframes' travel give a heading
        (it faced the world's +Z, so a problem turned with its character came back facing as before: a
        foot target alone at every keyframe, turned 90 deg, moved the joints 713 mm off the turned answer)."""
        left = self.model.body_frame(self.model.rest_world_pos[None])[0][:, 0]
        return float(np.arctan2(-left[2], left[0]))

    def neutral_yaw(self, keyframe: Keyframe) -> float | None:
        """The heading (radians about the vertical) the keyframe's targets give a neutral stance: the
        stance's hands and feet fitted onto them (``place_yaw``), as a reference pose is placed. In a
        stride the feet's line turns one way and the swinging hands' the other, so the fit faces the
        way the body does (the feet's line alone, as before, faced 70-87 deg off on walks). None when
        the targets give no heading: no left/right pair of hands or feet among them (a hand and the
        foot below it swing with the motion: fitted, a walk's keyframes faced up to 104 deg off)."""
        targets = keyframe.targets
        if not any(f"left_{e}" in targets and f"right_{e}" in targets for e in ("hand", "foot")):
            return None
        return self.place_yaw(*self.fit_points(self.stance(), keyframe))

    def neutral(self, keyframe: Keyframe, yaw: float | None = None) -> np.ndarray:
        """(D,) the neutral stance (``stance``) standing over the keyframe's targets.

        The ankles' midpoint lands on the feet targets' midpoint (one foot:
        that foot over its target; no feet: the pelvis at the hands' mean),
        facing ``neutral_yaw``; ``yaw`` (radians) where the targets give no
        heading (default ``rest_yaw``).
        """
        m = self.model
        q = self.stance()
        targets = keyframe.targets
        own = self.neutral_yaw(keyframe)
        yaw = own if own is not None else self.rest_yaw if yaw is None else yaw
        pelvis = m.slices["pelvis"]
        q[pelvis] = m.decompose("pelvis", about_vertical(np.array([yaw])))[0]
        _, pos = m.forward(q[None], full=False)
        feet = [e for e in ("left_foot", "right_foot") if e in targets]
        anchors = feet or list(targets)
        if not anchors:
            return q
        have = pos[0, [m.joint[e] for e in anchors]].mean(0) if feet else pos[0, m.joint["pelvis"]]
        goal = np.mean([targets[e].position for e in anchors], axis=0)
        q[:3] += goal - have
        return q

    def fit_points(self, q: np.ndarray, keyframe: Keyframe, pos: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) pose ``q``'s targeted effectors and (n, 3) their targets, file units (``pos``: q's FK
        positions (J, 3), if computed); a target far from the others' consensus (out of reach) is left
        out, when two or more remain."""
        m = self.model
        names = list(keyframe.targets)
        pos = m.forward(q[None], full=False)[1][0] if pos is None else pos
        have = pos[[m.joint[n] for n in names]].reshape(-1, 3)
        goal = np.array([keyframe.targets[n].position for n in names]).reshape(-1, 3)
        if not names:
            return have, goal
        keep = consensus(have, goal, self.config.place_outlier * m.leg_length)
        return have[keep], goal[keep]

    def place_yaw(self, have: np.ndarray, goal: np.ndarray) -> float | None:
        """The turn (radians about the vertical) that best takes points ``have`` (n, 3) onto ``goal``
        (2-D Procrustes in the ground plane; ``fit_points``); None when the goals do not fix one (spread
        horizontally by less than ``HierarchyConfig.heading_spread``)."""
        if len(goal) < 2:
            return None
        a, b = have[:, [0, 2]] - have[:, [0, 2]].mean(0), goal[:, [0, 2]] - goal[:, [0, 2]].mean(0)
        if np.linalg.norm(b) <= self.config.heading_spread * self.model.leg_length:
            return None
        return float(np.arctan2(np.sum(a[:, 1] * b[:, 0] - a[:, 0] * b[:, 1]), np.sum(a * b)))

    def place(self, q: np.ndarray, keyframe: Keyframe, yaw: float | None = None, *, fit_turn: bool = True
              ) -> np.ndarray:
        """(D,) pose ``q`` turned about the vertical and moved so its effectors best fit the targets.

        2-D Procrustes in the ground plane (yaw and horizontal shift,
        ``place_yaw``) plus the mean vertical offset: the reference pose keeps
        its shape and lands where the animator put the hands and feet. Where
        the targets fix no turn (one target), or with ``fit_turn`` False, turned
        by ``yaw`` (radians, default 0) and then moved.
        """
        if not keyframe.targets:
            return q.copy()
        have, goal = self.fit_points(q, keyframe)
        own = self.place_yaw(have, goal) if fit_turn else None
        yaw = own if own is not None else 0.0 if yaw is None else yaw
        return self._moved(q, about_vertical(np.array([yaw]))[0], have, goal)

    def _moved(self, q: np.ndarray, turn: np.ndarray, have: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(D,) pose ``q`` turned by ``turn`` (3, 3) and moved so the centroid of its points ``have``
        lands on that of ``goal`` (n, 3): the root's position and the pelvis's rotation, rigidly."""
        m = self.model
        shift = goal.mean(0) - have.mean(0) @ turn.T
        out = q.copy()
        out[:3] = turn @ q[:3] + shift
        pelvis = m.slices["pelvis"]
        out[pelvis] = m.decompose("pelvis", turn[None] @ m.compose("pelvis", q[None, pelvis]))[0]
        return out

    def place_tilted(self, q: np.ndarray, keyframe: Keyframe) -> np.ndarray | None:
        """(D,) pose ``q`` turned about any axis and moved so its effectors best fit the targets: 3-D
        Procrustes (``scipy.spatial.transform.Rotation.align_vectors``) of ``fit_points`` about their
        centroids, for a body ``place`` cannot stand upright on its targets (lying, upside down).
        None when fewer than three targets, or targets on a line (spread across it by less than
        ``HierarchyConfig.heading_spread``), leave the turn undetermined."""
        m = self.model
        have, goal = self.fit_points(q, keyframe)
        a, b = have - have.mean(0), goal - goal.mean(0)
        spread = self.config.heading_spread * m.leg_length
        if len(goal) < 3 or min(np.linalg.svd(x, compute_uv=False)[1] for x in (a, b)) <= spread:
            return None
        return self._moved(q, Rotation.align_vectors(b, a)[0].as_matrix(), have, goal)

    # --- lower level ---------------------------------------------------------------

    def candidates(self, upper_q: np.ndarray, keyframe: Keyframe, swivels: int | None = None,
                   floor: float | None = None) -> Candidates:
        """Limb candidates (``swivels``, default the body's) for every upper candidate of a keyframe.

        A planted foot (``planted_feet``) without a target direction is
        put flat, at its standing pitch (``flatten``), and keeps its heading
        while the knee swivels as far as the ankle's limits let it
        (``_planted``). A foot without a target keeps its upper candidate's leg; with the ``floor``
        (``floor_level``) its error is how far its lowest contact point lies below it, so the search
        counts a foot through the floor as a miss, and, when the body stands on free feet alone
        (``free_floor``), how far the lower of them hovers above the foot contact tolerance.
        """
        return self.candidates_of([(upper_q, keyframe, floor)], swivels)[0]

    def candidates_of(self, batches: list[tuple[np.ndarray, Keyframe, float | None]],
                      swivels: int | None = None) -> list[Candidates]:
        """``candidates`` of several keyframes' upper candidates (U_i, D), each with the floor, at once:
        one FK and one limb IK per limb over all their rows. Each row's numbers are its own (numpy's
        vectorised sines and roots may differ in the last bit by a row's place in the batch)."""
        upper_q = np.concatenate([u for u, *_ in batches])
        world_rot, world_pos = self.model.forward(upper_q, full=False)
        ends = np.cumsum([len(u) for u, *_ in batches])
        rows = [slice(e - len(u), e) for e, (u, *_) in zip(ends, batches, strict=True)]
        k = self.swivels if swivels is None else swivels
        values, errors = [{} for _ in batches], [{} for _ in batches]
        support = [planted_feet(self.model, key) for _, key, _ in batches]
        free = [free_floor(self.model, key, floor) for _, key, floor in batches]
        sunk = [np.zeros((len(u), 2)) for u, *_ in batches]  # per row and foot: free feet below the floor, hovering
        if any(f for f, _ in free):
            lowest = balance.foot_contact_points(self.model, world_pos, world_rot)[..., 1].min(axis=2)
            tolerance = balance.default_tolerance(self.model)
            for i, ((feet, stand), (_, _, floor)) in enumerate(zip(free, batches, strict=True)):
                own = [FEET.index(f) for f in feet]
                sunk[i][:, own] = np.maximum(floor - lowest[rows[i]][:, own], 0.0)
                if stand:
                    hover = np.maximum(lowest[rows[i]][:, own].min(axis=1) - floor - tolerance, 0.0)
                    sunk[i][:, own] = np.hypot(sunk[i][:, own], hover[:, None])
        for part, (effector, *_rest) in LIMBS.items():
            targeted = [i for i, (_, key, _) in enumerate(batches) if effector in key.targets]
            for i, (u, *_) in enumerate(batches):
                if i not in targeted:
                    values[i][part] = u[:, None, self.part_index[part]]
                    errors[i][part] = (sunk[i][:, FEET.index(effector)] if effector in FEET
                                       else np.zeros(len(u)))[:, None]
            if not targeted:
                continue
            take = np.concatenate([np.arange(len(upper_q))[rows[i]] for i in targeted])
            whole = len(take) == len(upper_q)
            goals, directions, flat = [], [], []
            for i in targeted:
                u, key, _ = batches[i]
                target = key.targets[effector]
                goals.append(np.broadcast_to(target.position, (len(u), 3)))
                directions.append(np.broadcast_to(np.nan if target.direction is None else target.direction,
                                                  (len(u), 3)))
                flat.append(np.full(len(u), effector in support[i]))
            v, e = self.solve_limb(part, world_rot if whole else world_rot[take],
                                   world_pos if whole else world_pos[take], np.concatenate(goals),
                                   np.concatenate(directions), upper_q[take][:, self.part_index[part]], k,
                                   np.concatenate(flat))
            starts = np.cumsum([0] + [len(batches[i][0]) for i in targeted])
            if self._limited[part]:
                e = np.hypot(e, self.rig_clamp(part, v, upper_q[take]))
            for i, a, b in zip(targeted, starts[:-1], starts[1:], strict=True):
                values[i][part], errors[i][part] = v[a:b], e[a:b]
        return [Candidates(u, values[i], errors[i], self.reach(u, key, world_pos[rows[i]]), world_pos[rows[i]])
                for i, (u, key, _) in enumerate(batches)]

    def rig_clamp(self, part: str, values: np.ndarray, upper_q: np.ndarray) -> np.ndarray:
        """(N, K) about how far (file units) the rig's own limits (``BodyModel.limits``) would move the
        limb's effector off where its candidates ``values`` (N, K, d) and upper candidates ``upper_q``
        (N, D) put it: per limited role carrying it, the role's largest excess (radians) times its rest
        distance to the effector, summed in quadrature. The search so counts a candidate the rig would
        turn back as one that misses (the polish, ``refine``, keeps poses within the limits exactly)."""
        n, k = values.shape[:2]
        total = np.zeros((n, k))
        for role, lever, places in self._limited[part]:
            if places is None:  # a role above the limb: the upper candidate's, the same for every swivel
                dofs = self.model.slices[role]
                own = np.broadcast_to(upper_q[:, None, dofs], (n, k, dofs.stop - dofs.start))
            else:
                own = values[..., places]
            slack = self.model.role_limit_slack(role, own.reshape(n * k, -1)).reshape(n, k, -1)
            total += (lever * np.maximum(-slack, 0.0).max(axis=2, initial=0.0)) ** 2
        return np.sqrt(total)

    def flatten(self, foot: str, directions: np.ndarray) -> np.ndarray:
        """(N, 3) foot link directions with the given headings and the pitch the foot has standing
        (``balance.standing_pose``: the rest pose's, or level where the rest pose does not stand)."""
        m = self.model
        rest = normalize(m.link_directions(*balance.standing_pose(m))[foot][0])
        heading = normalize(directions * np.array([1.0, 0.0, 1.0]))
        return normalize(heading * np.hypot(rest[0], rest[2]) + np.array([0.0, rest[1], 0.0]))

    def _planted(self, end: str, shin: np.ndarray, seed_angles: np.ndarray, secondary: np.ndarray,
                 turned: np.ndarray) -> np.ndarray:
        """(N, 3) flat directions (``flatten``) for planted feet on solved shins ``shin`` (N, 3, 3): the
        foot keeps its heading while the knee swivels, as far as the ankle's limits let it. From the seed's
        foot angles kept on the shin (``seed_angles``, which turn with the swivel) the heading turns
        towards the seed's foot turned with the leg's axis (``turned``: every swivel on the same foot)
        until the first ankle DOF reaches a limit (the DOF taken as moving in proportion to the turn)."""
        m = self.model
        own = self.flatten(end, shin @ m.compose(end, seed_angles) @ m.axes[end][0])
        want = self.flatten(end, turned)

        def angles(d: np.ndarray) -> np.ndarray:  # the ankle DOF that stand the foot along d, unclamped
            return m.decompose(end, np.swapaxes(shin, 1, 2) @ frame(d, secondary) @ frame(*m.axes[end]).T,
                               clamp=False)

        lo, hi = m.lower[m.slices[end]], m.upper[m.slices[end]]
        v0, v1 = angles(own), angles(want)
        step = v1 - v0
        share = np.divide(np.where(step > 0, hi - v0, lo - v0), step, out=np.full_like(step, np.inf),
                          where=np.abs(step) > 1e-12)  # of the turn, before each DOF meets its limit
        reach = np.clip(np.min(share, axis=1), 0.0, 1.0)
        reach[np.any((v0 < lo - 1e-9) | (v0 > hi + 1e-9), axis=1)] = 0.0  # no room to turn from
        start = np.arctan2(own[:, 0], own[:, 2])
        heading = start + reach * wrap(np.arctan2(want[:, 0], want[:, 2]) - start)
        return self.flatten(end, np.column_stack([np.sin(heading), np.zeros(len(heading)), np.cos(heading)]))

    def solve_limb(self, part: str, world_rot: np.ndarray, world_pos: np.ndarray, targets: np.ndarray,
                   directions: np.ndarray, seed: np.ndarray, swivels: int,
                   flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Two-bone IK with swivel candidates.

        Args:
            part: a limb part name.
            world_rot, world_pos: (N, J, ...) FK of N upper candidates (limbs at seed).
            targets: (N, 3) each candidate's effector target position.
            directions: (N, 3) its target direction (unit), NaN where it has none.
            seed: (N, d) the part's seed DOF values (kept for roles IK does not set).
            swivels: number of swivel candidates K.
            flat: (N,) put the foot flat (``flatten``) where the target has no direction.

        Returns:
            values (N, K, d) and remaining effector error (N, K) in file units.
        """
        m = self.model
        _, upper, lower, end = LIMBS[part]
        a, b = self.lengths[part]
        n, k = len(world_pos), swivels
        parent_role = m.parent[upper]
        # one row per (upper candidate, swivel)
        e_par = np.repeat(world_rot[:, m.joint[parent_role]] @ m.A[parent_role], k, axis=0)
        s = np.repeat(world_pos[:, m.joint[upper]], k, axis=0)
        # φ = 0 (the middle swivel) = the seed's own bending direction, turned with the limb's axis by the
        # least rotation. Where the seed bends it is read from its limb plane; where it is straight, from its
        # upper link's frame (``hinge_axis`` blends the two): a straight limb's elbow or knee position says
        # nothing (a rig whose knee sits off the hip-ankle line by its offsets would point it sideways, and
        # the thigh's twist and the foot's heading with it)
        root, middle, tip = (world_pos[:, m.joint[r]] for r in (upper, lower, end))
        seed_axis = normalize(tip - root)
        seed_hinge = hinge_axis(normalize(middle - root), normalize(tip - middle),
                                (world_rot[:, m.joint[upper]] @ m.A[upper]) @ m.axes[upper][1])
        seed_axis, seed_bend = (np.repeat(v, k, axis=0) for v in (seed_axis, normalize(np.cross(seed_axis, seed_hinge))))
        phi = np.tile(np.linspace(-self.swivel_range, self.swivel_range, k) if k > 1 else np.zeros(1), n)
        folded = np.sqrt(a * a + b * b - 2 * a * b * np.cos(np.pi - m.upper[m.slices[lower]][0]))
        goal = np.repeat(targets, k, axis=0)
        position = goal
        for _ in range(self.config.ik_passes):
            # aim at the goal; then correct it by what the rig's own links left (a hinge whose link is not
            # square to its axis, or a joint limit, leaves the planar solution off by a little)
            to_goal = goal - s
            dist = np.linalg.norm(to_goal, axis=1)
            axis = to_goal / dist[:, None]
            d = np.clip(dist, self.config.ik_fold_clip * folded, self.config.ik_straight_clip * (a + b))
            turned = least_turn(seed_axis, axis, seed_bend)  # square to the axis, but for rounding
            r0 = normalize(turned - np.sum(turned * axis, 1, keepdims=True) * axis)
            radial = np.cos(phi)[:, None] * r0 + np.sin(phi)[:, None] * np.cross(axis, r0)
            cos_a = (a * a + d * d - b * b) / (2 * a * d)
            elbow_dir = cos_a[:, None] * axis + np.sqrt(np.clip(1 - cos_a ** 2, 0, 1))[:, None] * radial
            lower_dir = d[:, None] * axis - a * elbow_dir
            hinge = normalize(np.cross(elbow_dir, lower_dir))
            goal_upper = frame(elbow_dir, hinge) @ frame(*m.axes[upper]).T
            v_upper = m.decompose(upper, np.swapaxes(e_par, 1, 2) @ goal_upper)
            e_upper = e_par @ m.compose(upper, v_upper)
            v_lower = m._hinge_angle(lower, np.einsum("nba,nb->na", e_upper, lower_dir), clamp=True)
            e_lower = e_upper @ m.compose(lower, v_lower)
            reached = s + a * (e_upper @ m.axes[upper][0]) + b * (e_lower @ m.axes[lower][0])
            goal = goal + (position - reached)
        values = np.repeat(seed, k, axis=0)
        values[:, self._local(part, upper)] = v_upper
        values[:, self._local(part, lower)] = v_lower
        direction = np.repeat(directions, k, axis=0)
        laid = np.repeat(flat, k) & np.isnan(direction[:, 0])
        if laid.any():
            direction[laid] = self._planted(end, e_lower[laid], values[laid][:, self._local(part, end)],
                                            -hinge[laid], least_turn(seed_axis[laid], axis[laid], np.repeat(
                                                (world_rot[:, m.joint[end]] @ m.A[end]) @ m.axes[end][0], k,
                                                axis=0)[laid]))
        given = ~np.isnan(direction[:, 0])
        if given.any():
            secondary = hinge[given] if end.endswith("hand") else -hinge[given]
            goal_end = frame(direction[given], secondary) @ frame(*m.axes[end]).T
            ends = values[given]
            ends[:, self._local(part, end)] = m.decompose(end, np.swapaxes(e_lower[given], 1, 2) @ goal_end)
            values[given] = ends
        error = np.linalg.norm(reached - position, axis=1)
        return values.reshape(n, k, -1), error.reshape(n, k)

    def _local(self, part: str, role: str) -> np.ndarray:
        """Positions of ``role``'s DOF within the part's DOF vector."""
        idx = np.arange(self.model.dof)[self.model.slices[role]]
        return np.searchsorted(self.part_index[part], idx)


class Trunk:
    """The simplified model's trunk: where the limb roots (shoulders, hips) go as the upper parameters move.

    Built from one seed posture: each limb root and each torso joint is
    rigid in the frame of the torso role that carries it (the clavicles keep
    their seed angles), so moving the root, turning the pelvis and bending
    the spine and chest moves them exactly as the whole-body FK would, at the
    cost of one batched rotation and a few products.
    """

    def __init__(self, body: SimplifiedBody, seed: np.ndarray):
        m = self.model = body.model
        self.body, self.seed = body, seed
        frames = m.frames(seed[None])
        _, pos = m.forward(seed[None], full=False)
        self.heading = m.heading(seed[None])[0]
        self.pelvis_frame = frames["pelvis"][0]
        self.chain = [r for r in body.torso_roles]  # spine and chest, parent first
        self.offset = {r: frames[m.parent[r]][0].T @ (pos[0, m.joint[r]] - pos[0, m.joint[m.parent[r]]])
                       for r in self.chain}
        self.limb_roots = [LIMBS[p][1] for p in LIMBS]
        self.carrier, self.root_offset = {}, {}
        # a limb root rides the trunk role its skeleton hangs it from (3ds Max Biped's thighs hang
        # under its spine joint, not the pelvis): the nearest one among its skeleton ancestors
        trunk = {m.joint[r]: r for r in ("pelvis", *self.chain)}
        for role in self.limb_roots:
            carrier = next(trunk[j] for j in m.skeleton.ancestors(m.joint[role]) if j in trunk)
            self.carrier[role] = carrier
            self.root_offset[role] = frames[carrier][0].T @ (pos[0, m.joint[role]] - pos[0, m.joint[carrier]])
        self.index = {r: i for i, r in enumerate(self.limb_roots)}
        # the rotation vectors ``roots`` turns by (the pelvis's turn, then each chain role's swing and
        # twist) are affine in the upper parameters: its seed's, plus the pelvis turn (3:6) and a share of
        # the bend (6:9) through the roles' DOF axes (``BodyModel._swing_twist_vectors`` is linear)
        n = len(self.chain)
        self._vector_base = np.zeros((1 + 2 * n, 3))
        self._vector_basis = np.zeros((UPPER_DIM, 1 + 2 * n, 3))
        self._vector_basis[3:6, 0] = np.eye(3)
        for i, r in enumerate(self.chain):
            self._vector_base[1 + 2 * i:3 + 2 * i] = m._swing_twist_vectors(r, seed[m.slices[r]])
            swing, twist = m._swing_twist_vectors(r, np.eye(3) / n)  # rows: a unit of each bend parameter
            self._vector_basis[6:9, 1 + 2 * i], self._vector_basis[6:9, 2 + 2 * i] = swing, twist
        self._vector_basis = self._vector_basis.reshape(UPPER_DIM, -1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the upper parameters keeping every torso joint within its limits."""
        m, n = self.model, len(self.chain)
        lower = np.array([-np.inf] * 3 + [-np.pi] * 3 + [-np.inf] * 3)
        upper = -lower
        for r in self.chain:
            sl = m.slices[r]
            lower[6:] = np.maximum(lower[6:], n * (m.lower[sl] - self.seed[sl]))
            upper[6:] = np.minimum(upper[6:], n * (m.upper[sl] - self.seed[sl]))
        return np.minimum(lower, 0.0), np.maximum(upper, 0.0)

    def roots(self, params: np.ndarray) -> np.ndarray:
        """(N, 4, 3) world positions of the limb roots (``index`` order) for upper parameters (N, 9)."""
        m = self.model
        h = self.heading
        pos = {"pelvis": self.seed[:3] + params[:, :3] @ h.T * m.leg_length}
        mats = from_rotvec((params @ self._vector_basis).reshape(len(params), -1, 3) + self._vector_base)
        frames = {"pelvis": h @ mats[:, 0] @ h.T @ self.pelvis_frame}
        for i, r in enumerate(self.chain):
            parent = m.parent[r]
            pos[r] = pos[parent] + frames[parent] @ self.offset[r]
            frames[r] = frames[parent] @ m._combine(r, mats[:, 1 + 2 * i], mats[:, 2 + 2 * i])
        return np.stack([pos[self.carrier[r]] + frames[self.carrier[r]] @ self.root_offset[r]
                         for r in self.limb_roots], axis=1)


def shell_excess(roots: dict[str, np.ndarray], shells, n: int) -> np.ndarray:
    """(N, E) how far (file units) each targeted axis lies outside its reachable shell (<= 0: inside),
    from the limb roots' positions ``roots`` (upper role -> (N, 3)) and ``SimplifiedBody.shells``;
    (N, 1) of -inf with no targeted limb."""
    if not shells:
        return np.full((n, 1), -np.inf)
    d = np.stack([np.linalg.norm(goal - roots[LIMBS[part][1]], axis=-1) for part, goal, _, _ in shells], axis=1)
    folded, straight = np.array([f for _, _, f, _ in shells]), np.array([s for *_, s in shells])
    return np.maximum(d - straight, folded - d)


def _foot_heights(keyframe: Keyframe) -> dict[str, float]:
    """Targeted foot -> its target's height above the ground, the lowest foot target (file units, Y up)."""
    feet = {e: keyframe.targets[e].position[1] for e in ("left_foot", "right_foot") if e in keyframe.targets}
    ground = min(feet.values(), default=0.0)
    return {e: y - ground for e, y in feet.items()}


def consensus(have: np.ndarray, goal: np.ndarray, outlier: float) -> np.ndarray:
    """(n,) bools: the points ``have`` (n, 3) whose ``goal`` (n, 3) agrees with the others': each one's
    offset from the mean shift within ``outlier`` (file units) of the median such offset (a target far
    from the others' consensus, out of reach, must not turn or move a fit). All of them when fewer
    than two would remain."""
    off = np.linalg.norm(goal - have - (goal.mean(0) - have.mean(0)), axis=1)
    keep = off < outlier + np.median(off)
    return keep if keep.sum() >= 2 else np.ones(len(off), bool)


def free_feet(keyframe: Keyframe, floor: float | None) -> dict[str, float]:
    """The feet ``keyframe`` leaves without a target -> ``floor``, the floor under them (``floor_level``);
    none when the floor is unknown."""
    return {} if floor is None else {f: floor for f in FEET if f not in keyframe.targets}


def floor_level(model: BodyModel, keyframes: list[Keyframe]) -> float | None:
    """The floor under the feet keyframes leave without a target (file units, Y up: the level of the sole
    of a foot standing flat on it), which such a foot must not go through: the lowest foot target of
    every keyframe less that ankle's height standing (``balance.ankle_height``); None when no keyframe
    targets a foot (nothing says where the floor is). One level for the whole problem: a keyframe's own
    lowest foot target may be raised (on a step, a kick), and lifted the foot left free to it (a
    review's finding: 468-492 mm up, both feet called supporting). Before, a foot without a target
    had no floor at all: the clip's own frames with one foot targeted left the other 110 mm below the
    targeted one's floor, feet targeted at the first and last keyframes only left one 308 mm under it
    (a helper's sweep of 115_06). Known limit: a floor from feet on their toes lies their toes' lift
    too high."""
    return min((_sole(model, k, f) for k in keyframes for f in FEET if f in k.targets), default=None)


def _sole(model: BodyModel, keyframe: Keyframe, foot: str) -> float:
    """The height (file units) of the sole of ``foot`` standing flat where its target puts its ankle."""
    return keyframe.targets[foot].position[1] - balance.ankle_height(model, foot.split("_", 1)[0])


def free_floor(model: BodyModel, keyframe: Keyframe, floor: float | None) -> tuple[dict[str, float], bool]:
    """``free_feet`` of ``keyframe`` and whether the body stands on one of them: when no foot it targets
    stands on the floor (its ankle within the foot contact tolerance, or its toe reach, of its height
    standing there), the lower free foot rests on it, not hovering (a review's finding: a lifted body's
    balance cost nothing; a helper's: a keyframe targeting only a raised foot left the other 120 mm up)."""
    free = free_feet(keyframe, floor)
    if not free:
        return free, False
    tolerance = balance.default_tolerance(model)
    standing = [f for f in FEET if f in keyframe.targets
                and _sole(model, keyframe, f) - floor <= max(tolerance, balance.toe_reach(model, f.split("_", 1)[0]))]
    return free, not standing


def planted_feet(model: BodyModel, keyframe: Keyframe, tolerance: float | None = None) -> list[str]:
    """Feet flat on the ground: their targets lie within ``tolerance`` (file units; default
    ``balance.default_tolerance``: the foot contact tolerance) of the ground, the lowest foot target.
    They are the body's footing: put flat, and held last when targets conflict."""
    tolerance = balance.default_tolerance(model) if tolerance is None else tolerance
    return [e for e, h in _foot_heights(keyframe).items() if h <= tolerance]


def supporting_feet(model: BodyModel, keyframe: Keyframe) -> list[str]:
    """Feet the body may stand on (the support of the balance term): the planted ones, and a raised
    foot whose target lies within its toe reach of the ground (``balance.toe_reach``), a foot on its
    toes (at toe-off, a heel raised). Without them a walking body was made to balance on one foot
    whenever the other's heel rose: on the bundled CC clips' own frames (every 1/80th of each clip),
    the real performer's centre of mass lay over 2 cm outside that support in 30–67 % of the frames of
    the walks (002_01, 003_01, 007_01) and the dance (005_04); with the feet on their toes, in 6–34 %
    (the box lifts: 0 % either way)."""
    tolerance = balance.default_tolerance(model)
    return [e for e, h in _foot_heights(keyframe).items()
            if h <= max(tolerance, balance.toe_reach(model, e.split("_", 1)[0]))]


def _root_span(p: tuple[list[int], list[float]], o: tuple[list[int], list[float]], pos: np.ndarray) -> float:
    """The farthest two limb roots can be apart (file units), from their chains (limb root, then
    the turning joints above it, with the rest lengths along them): each point is rigid in the
    frame of the next, so the two points just below the chains' lowest common joint (or their top
    points, rigid in the root's frame) keep their rest distance, and the links below them at most
    straighten out."""
    (points_p, lengths_p), (points_o, lengths_o) = p, o
    common = next((i for i, j in enumerate(points_p) if j in points_o), len(points_p))
    if common < len(points_p) and (common == 0 or points_o.index(points_p[common]) == 0):
        return lengths_p[common] + lengths_o[points_o.index(points_p[common])]  # one root lies on the other's chain
    k = common - 1
    m = (points_o.index(points_p[common]) if common < len(points_p) else len(points_o)) - 1
    return lengths_p[k] + lengths_o[m] + float(np.linalg.norm(pos[points_p[k]] - pos[points_o[m]]))
