"""The generate pipeline: reference → rewards → search → refine → interpolate.

``Generator`` runs the stages in order and keeps the search's caches, so
``move_target`` re-learns only what one edited keyframe touches. Each stage
lives in its own module (``retarget``, ``reward``, ``balance``, ``search``,
``refine``, ``interpolate``); this module only wires them and reports.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import balance
from .config import PipelineConfig, ReferenceConfig, RefineConfig, RewardConfig
from .errors import DataPoseError
from .hierarchy import SimplifiedBody, floor_level, free_feet, free_floor, planted_feet, supporting_feet
from .interpolate import hold_planted_feet, interpolate_keyframes
from .model import BodyModel
from .reference import misfits, shared_frames, suggest_reference_frames
from .refine import canonical, refine
from .reward import estimate_mu, estimate_sigma, zero_mu
from .search import Search, Settings, on_the_floor, support_margins
from .targets import EFFECTORS, Keyframe, Target, targets_key


@dataclass(frozen=True)
class Options(PipelineConfig):
    """What to generate with (angles in radians): the pipeline's numbers (``config.PipelineConfig``:
    ``sigma_c``, ``tolerance_m``, ``accept_m``, ...) and the stages' configurations, plus:

    Attributes:
        mu: "estimated" (from the reference, the paper's method) or "zero" (its baseline).
        sigma: "estimated" (per joint from the data, ours) or a constant σ.
        metres_per_unit: the character's unit (for reports).
        max_metres_per_unit: the largest plausible metres per unit when the unit is a guess
            (``units.UnitGuess``): tolerances are set with it, so they hold in the real unit
            whatever it is; None when the unit is known.
        reference_start: the number the reference clip's first frame goes by in messages (0, the
            clip's own index; in Blender the reference action's first frame).
        reference_pace: reference frames per keyframe frame when both play in real time (the
            keyframes' frame time over the reference's, seconds over seconds: 1 in Blender, where
            both are the scene's; the CLI's files may differ), for the suggestion's timing prior.
        settings: the search settings (``config.Settings``).
        refine, reward, reference: the other stages' numbers (``config.RefineConfig``,
            ``RewardConfig``, ``ReferenceConfig``).
    """

    mu: str = "estimated"
    sigma: str | float = "estimated"
    metres_per_unit: float = 1.0
    max_metres_per_unit: float | None = None
    reference_start: int = 0
    reference_pace: float = 1.0
    settings: Settings = field(default_factory=Settings)
    refine: RefineConfig = field(default_factory=RefineConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)


@dataclass
class Result:
    keyframe_q: np.ndarray        # (T, D) keyframe poses
    frames_q: np.ndarray          # (F, D) every frame from the first keyframe to the last
    report: dict
    warnings: list[str]


class Generator:
    """Keyframe poses for a character from targets, optionally guided by a reference clip.

    Args:
        model: the character.
        keyframes: at least two keyframes with targets.
        reference_q: (N, D) the reference clip retargeted onto ``model``, or None
            (then μ must be "zero").
        options: what to generate with.
    """

    def __init__(self, model: BodyModel, keyframes: list[Keyframe], reference_q: np.ndarray | None = None,
                 options: Options | None = None):
        self.model, self.options = model, options or Options()
        self.keyframes = [replace(k) for k in keyframes]
        if len(self.keyframes) < 2:
            raise DataPoseError(f"at least 2 keyframes are needed, got {len(self.keyframes)}")
        self.timings: dict[str, float] = {}
        self._refined: dict[tuple, object] = {}
        self._finished: tuple | None = None  # the last finished (solution, refinements), for ``preview``
        start = time.perf_counter()
        if self.options.mu == "estimated" and reference_q is None:
            raise DataPoseError("mu 'estimated' needs a reference clip")
        self.reference_q = reference_q if self.options.mu == "estimated" else None
        self._given_frames = [k.reference_frame for k in self.keyframes]  # the user's; the rest are suggested
        self._reference_pos = None  # the reference clip's FK (layouts: suggested frames, misfits)
        self._fits: dict = {}  # the reference poses' changes to meet the targets (``refine_by_pose``)
        settings = self.options.settings
        # one simplified body for the reference frames' pose fit and the search: they solve the same seeds
        self._body = SimplifiedBody(model, swivels=settings.swivels, config=settings.hierarchy)
        mu, sigma, reference = self._rewards()
        if self.reference_q is None:
            settings = replace(settings, use_reference_seed=False, posture_weight=0.0)
        self.search = Search(model, self.keyframes, mu, sigma, reference, settings, unfit=set(self._misfits),
                             body=self._body)
        self.timings["rewards"] = time.perf_counter() - start

    def _rewards(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """μ (T-1, D), σ (T-1, D) and the reference poses q̂_t (T, D) for the current keyframes.

        Reference frames the user did not give are suggested from the
        targets (again after every edit, as a solve from scratch would).
        """
        T, D = len(self.keyframes), self.model.dof
        self._misfits = {}
        if self.reference_q is None:
            mu, reference, ref_frames = zero_mu(T, D), None, None
        else:
            asked = [replace(k, reference_frame=f) for k, f in zip(self.keyframes, self._given_frames, strict=True)]
            if self._reference_pos is None:
                self._reference_pos = self.model.forward(self.reference_q, full=False)[1]
            ref_frames = suggest_reference_frames(self.model, self.reference_q, asked, self._reference_pos,
                                                  self.options.reference, start=self.options.reference_start,
                                                  pace=self.options.reference_pace, body=self._body,
                                                  fits=self._fits)
            for i, frame in enumerate(ref_frames):
                self.keyframes[i] = replace(self.keyframes[i], reference_frame=frame)
            self._find_misfits()
            mu, reference = estimate_mu(self.reference_q[ref_frames]), self.reference_q[ref_frames]
        o = self.options
        if o.sigma == "estimated" and ref_frames is not None:
            sigma = estimate_sigma(self.reference_q, ref_frames, sigma_c=o.sigma_c, floor=o.sigma_c * o.sigma_floor,
                                   config=o.reward)
        else:
            value = o.sigma_c if o.sigma == "estimated" else float(o.sigma)
            sigma = np.full((T - 1, D), value)
        return mu, sigma, reference

    def _find_misfits(self) -> None:
        """The keyframes whose reference frame is unlike their targets (``reference.misfits``), by index."""
        given = {t for t, f in enumerate(self._given_frames) if f is not None}
        self._misfits = {m.keyframe: m for m in misfits(self.model, self.keyframes, self._reference_pos, given,
                                                        self.options.reference,
                                                        self.options.settings.hierarchy.place_outlier)}

    @property
    def _metres_per_unit(self) -> float:
        """The unit tolerances are converted with: the largest plausible one (the fewest units per mm)."""
        o = self.options
        return o.metres_per_unit if o.max_metres_per_unit is None else max(o.metres_per_unit, o.max_metres_per_unit)

    @property
    def tolerance(self) -> float:
        """Effector tolerance in file units: what refinement aims for."""
        return self.options.tolerance_m / self._metres_per_unit

    @property
    def accept(self) -> float:
        """Effector error (file units) accepted as met, without refinement or a warning."""
        return self.options.accept_m / self._metres_per_unit

    def run(self) -> Result:
        """Search, refine, interpolate and report (re-uses every cache still valid)."""
        start = time.perf_counter()
        solution = self.search.solve()
        self.timings["search"] = time.perf_counter() - start
        self.solution = solution
        return self._finish(solution)

    def alternative(self, t: int, index: int, k: int | None = None) -> Result:
        """The ``index``-th of the k best alternatives at keyframe ``t`` (0 = the solution), finished
        like ``run`` (refined, interpolated, reported). Call after ``run``."""
        alternatives = self.search.alternatives(t, k)
        return self._finish(alternatives[index % len(alternatives)])

    def _finish(self, solution) -> Result:
        start = time.perf_counter()
        floor = floor_level(self.model, self.keyframes)
        refined = [self._refine(t, q, floor=floor) for t, q in enumerate(solution.q)]
        keyframe_q = np.stack([r.q for r in refined])
        self.timings["refine"] = time.perf_counter() - start
        start = time.perf_counter()
        frames = [k.frame for k in self.keyframes]
        frames_q = hold_planted_feet(self.search.body, self.keyframes,
                                     interpolate_keyframes(frames, keyframe_q, self.model))
        self.timings["interpolate"] = time.perf_counter() - start
        self._finished = (solution, refined)
        return Result(keyframe_q, frames_q, *self._report(solution, keyframe_q, refined, self.keyframes))

    def preview(self, moves, aims=(), *, settle: bool = False) -> Result:
        """A quick pose for targets being dragged (live mode): the last result with each moved
        keyframe's pose polished onto its new targets (``refine``, from that pose), interpolated and
        reported. Nothing is re-learnt and the generator keeps its targets: ``move_targets`` on the same
        moves then gives the result a fresh generate would. ``moves`` as in ``move_targets``; call after
        ``run``. ``aims``: ``[(t, effector, position), ...]``, where an effector is polished to instead
        of its target (a rig that moves it by constraints the model does not read: the add-on aims past
        the target by the rig's miss); the footing (planted and supporting feet, the feet held between
        keyframes) and the report stay the targets'. ``settle``: a target out of reach gets the closest
        reach a generate gives (``refine``'s ``settle``: the rig-following's bakes), not a live drag's
        quicker one."""
        if self._finished is None:
            raise RuntimeError("preview needs a result first (run)")  # a caller's bug, not bad input
        solution, refined = self._finished
        keyframes, refined, edits = list(self.keyframes), list(refined), self._edits(moves)
        for t, effector, target in edits:
            keyframes[t] = replace(keyframes[t], targets={**keyframes[t].targets, effector: target})
        aimed = list(keyframes)
        for t, effector, target in self._edits([(t, e, at, None) for t, e, at in aims]):
            old = aimed[t].targets[effector]
            aimed[t] = replace(aimed[t], targets={**aimed[t].targets, effector: replace(old, position=target.position)})
        floor = floor_level(self.model, keyframes)
        for t in sorted({t for t, _, _ in edits} | {t for t, _, _ in aims}):
            refined[t] = self._refine(t, refined[t].q, aimed[t], footing=keyframes[t], settle=settle, floor=floor)
        keyframe_q = np.stack([r.q for r in refined])
        frames_q = hold_planted_feet(self.search.body, keyframes,
                                     interpolate_keyframes([k.frame for k in keyframes], keyframe_q, self.model))
        return Result(keyframe_q, frames_q, *self._report(solution, keyframe_q, refined, keyframes))

    def _refine(self, t: int, q: np.ndarray, keyframe: Keyframe | None = None, footing: Keyframe | None = None,
                settle: bool = True, floor: float | None = None):
        """Refine keyframe ``t``'s pose, reusing earlier results for the same pose and targets
        (re-learning often brings a keyframe back to a posture it had before). It starts from
        ``refine.canonical(q)`` (within the limits), so the same searched pose gives the same result bit for bit.
        ``footing``: the keyframe whose targets say which feet are planted and support the body (default
        ``keyframe``; ``preview``'s aims move targets, not the footing); ``settle``: ``refine``'s (False for
        ``preview``: a quick closest reach); ``floor``: the floor under the feet it leaves without a
        target (``hierarchy.floor_level``; None: unknown)."""
        q = np.clip(canonical(q, self.options.refine), self.model.lower, self.model.upper)  # the grid may step past a limit
        keyframe = self.keyframes[t] if keyframe is None else keyframe
        footing = keyframe if footing is None else footing
        free, stand = free_floor(self.model, footing, floor)
        key = (t, q.tobytes(), targets_key(keyframe), targets_key(footing), settle, tuple(free.items()), stand)
        if key not in self._refined:
            load, m, o = self.search.settings.load, self.model, self.options
            fk = m.forward(q[None], full=False)
            support = tuple(planted_feet(m, footing))
            min_margin = o.min_margin * m.leg_length
            # planted feet are held flat as the pose being polished has them
            dirs = m.link_directions(*fk)
            flat = {f: dirs[f][0] / np.linalg.norm(dirs[f][0]) for f in support}
            if len(self._refined) > o.refine_cache:
                self._refined.clear()
            self._refined[key] = refine(m, q, keyframe, tolerance=self.tolerance, accept=self.accept,
                                        hold=flat, support=support, floor=free, stand=stand, min_margin=min_margin, fk=fk,
                                        margin=lambda poses, fk: support_margins(m, poses, footing, load, fk,
                                                                                 floor=free),
                                        settle=settle, config=o.refine)
        return self._refined[key]

    def move_target(self, t: int, effector: str, position, direction=None) -> Result:
        """Move one target of keyframe ``t`` and re-learn (see ``move_targets``)."""
        return self.move_targets([(t, effector, position, direction)])

    def move_targets(self, moves) -> Result:
        """Move targets, ``[(t, effector, position, direction or None), ...]``, and re-learn once.

        Only what the edits touch is rebuilt: the moved keyframes' candidates,
        the tables beside them, and whatever a changed suggested reference
        frame changes; the result equals a Generator built from scratch on
        the edited targets.
        """
        edits = self._edits(moves)
        for t, effector, target in edits:
            self.keyframes[t] = replace(self.keyframes[t], targets={**self.keyframes[t].targets, effector: target})
        # the search compares every keyframe's targets with its own, so an edit never goes unseen
        if None in self._given_frames:  # suggested frames may follow the moved targets
            rewards = self._rewards()
            self.search.update(self.keyframes, *rewards, moved={t for t, _, _ in edits}, unfit=set(self._misfits))
        else:
            if self.reference_q is not None:
                self._find_misfits()
            self.search.update(self.keyframes, self.search.mu, self.search.sigma, self.search.reference,
                               moved={t for t, _, _ in edits}, unfit=set(self._misfits))
        return self.run()

    def _edits(self, moves) -> list[tuple[int, str, Target]]:
        """``[(t, effector, Target), ...]`` of ``moves`` (see ``move_targets``), every one checked first."""
        T = len(self.keyframes)
        edits = []
        for t, effector, position, direction in moves:
            if effector not in EFFECTORS:
                raise DataPoseError(f"unknown effector {effector!r} (expected one of {', '.join(EFFECTORS)})")
            if not -T <= t < T:
                raise DataPoseError(f"keyframe index {t} out of range (there are {T} keyframes)")
            edits.append((t % T, effector, Target(np.asarray(position, float),
                                                  None if direction is None else np.asarray(direction, float))))
        return edits

    def _report(self, solution, keyframe_q, refined, keyframes) -> tuple[dict, list[str]]:
        m, unit = self.model, self.options.metres_per_unit
        rot, pos = m.forward(keyframe_q, full=False)
        com = balance.centre_of_mass(m, pos, rot, load=self.search.settings.load)
        warnings, entries, floor = [], [], floor_level(m, keyframes)
        for t, key in enumerate(keyframes):
            fk = (rot[t:t + 1], pos[t:t + 1])
            free = free_feet(key, floor)
            margin = float(support_margins(m, keyframe_q[t][None], key, self.search.settings.load, fk,
                                           com[t:t + 1], floor=free)[0])
            support = supporting_feet(m, key) + on_the_floor(m, balance.foot_contact_points(m, pos[t], rot[t])[0],
                                                             free)
            # outside the support (the margin's feet) by more than the balance term's scale (where its cost
            # grows linearly); a closest reach leaves balance aside, and its warning says why
            if (support and not refined[t].out_of_reach and np.isfinite(margin)
                    and margin < -self.search.settings.balance_scale * m.leg_length):
                warnings.append(f"keyframe {key.frame}: the centre of mass is {-margin * unit * 1000:.0f} mm outside "
                                f"the support of the {' and '.join(f.replace('_', ' ') for f in support)}: "
                                "the pose may look off balance (or held by something)")
            if t + 1 < len(keyframes) and self.reference_q is not None:
                warnings += shared_frames(keyframes[t:t + 2], [k.reference_frame for k in keyframes[t:t + 2]],
                                          {i for i in (0, 1) if self._given_frames[t + i] is None},
                                          len(self.reference_q), self.options.reference_start)
            if t in self._misfits:
                lender = self.search.lender(t)
                warnings.append(self._misfits[t].message(self.options.reference_start,
                                                         None if lender is None else keyframes[lender].frame))
            for name, err in refined[t].out_of_reach.items():
                warnings.append(f"keyframe {key.frame}: {name} target out of reach, missed by {err:.4g} units "
                                f"({err * unit * 1000:.1f} mm); the closest reach is used")
            for name, angle in refined[t].direction_errors.items():
                if angle > self.options.refine.accept_angle:
                    warnings.append(f"keyframe {key.frame}: {name} direction missed by {np.degrees(angle):.1f} deg "
                                    "(the joint limits, or the other targets held); the closest found is used")
            entries.append({
                "frame": key.frame, "reference_frame": key.reference_frame,
                "effector_error": refined[t].errors,
                "effector_error_mm": {n: e * unit * 1000 for n, e in refined[t].errors.items()},
                "out_of_reach_mm": {n: e * unit * 1000 for n, e in refined[t].out_of_reach.items()},
                "direction_error_deg": {n: float(np.degrees(a)) for n, a in refined[t].direction_errors.items()},
                "com": com[t].tolist(), "support_feet": support, "planted_feet": planted_feet(m, key),
                "support_margin": margin if np.isfinite(margin) else None, "com_inside_support": margin > 0,
                "search_balance_cost": float(solution.balance[t]),
            })
        self.timings["total"] = sum(self.timings[k] for k in ("rewards", "search", "refine", "interpolate"))
        report = {"keyframes": entries, "objective": solution.value,
                  "max_effector_error_mm": max((e for k in entries for e in k["effector_error_mm"].values()),
                                               default=0.0),
                  "warnings": warnings, "timings": dict(self.timings)}
        return report, warnings
