"""Every tuning number of the generate pipeline, one frozen configuration per stage.

Each stage reads its numbers from its configuration object, passed in with a
default instance: ``SimplifiedBody(model, config=HierarchyConfig())``,
``Search(..., settings=Settings())`` (the search's ``Settings``, holding the
hierarchy's), ``refine(..., config=RefineConfig())``,
``suggest_reference_frames(..., config=ReferenceConfig())``,
``estimate_sigma(..., config=RewardConfig())``, ``retarget.source_up(...,
config=RetargetConfig())`` and the balance functions' ``config=BalanceConfig()``;
``pipeline.Options`` is a ``PipelineConfig`` plus the user's problem choices,
and carries the other stages' configurations to them. The Blender add-on's property defaults come from here too,
and its own numbers are ``AddonConfig``'s.

Every field is declared with ``number(default, unit, doc)``: ``unit`` is
the field's unit (``"unitless"`` for ratios, counts, choices and nested
configurations) and ``doc`` what it means, why it has this value and where it
was measured (or that it is a design choice). The class docstrings list them
(``Attributes:``), built from the same declarations.

Measured on: the development pair (CMU 115_10 keyframes and truth against the
115_02 reference, ``tests/dev_problem.py``, ``scripts/evaluate.py``,
``results/evaluation.md``), the reference-frame sweep
(``scripts/evaluate_suggestion.py``, ``results/suggestion.md``) and the reach
cases (``scripts/evaluate_reach.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


def number(default, unit: str, doc: str, *, factory=None):
    """A documented configuration field (``factory``: build the default, for nested configurations)."""
    metadata = {"unit": unit, "doc": doc}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


def documented(cls):
    """A frozen dataclass whose docstring lists its fields' units and documentation."""
    cls = dataclass(frozen=True)(cls)
    lines = [f"    {f.name} ({f.metadata['unit']}): {f.metadata['doc']}" for f in dataclasses.fields(cls)]
    cls.__doc__ = f"{cls.__doc__.rstrip()}\n\n    Attributes:\n" + "\n".join(lines) + "\n"
    return cls


@documented
class HierarchyConfig:
    """The simplified body's numbers (``hierarchy.SimplifiedBody``): upper candidates, two-bone IK."""

    neutral_stance: tuple = number(
        (("upper_arm.elevate", -70.0), ("forearm.flex", 20.0), ("thigh.flex", 5.0), ("shin.flex", 10.0)),
        "degrees",
        "the neutral stance, (DOF name without its side, angle) for both sides: arms by the sides, elbows "
        "and knees a little bent, every other DOF 0 (the canonical T-pose); the seed when there is no "
        "reference (the paper's μ = 0 baseline). A design choice (a relaxed standing pose).")
    ik_passes: int = number(
        2, "unitless",
        "two-bone IK passes per limb (a count): each re-aims at the target corrected by what the last one "
        "missed (a hinge whose link is not square to its axis, a joint limit). Measured on the development "
        "problem: the best candidate's miss 1e-3 leg lengths after 1 pass (CC arms), 3e-13 after 2.")
    ik_fold_clip: float = number(
        1.001, "unitless",
        "the IK's shoulder/hip-to-target distance is kept at least this factor times the limb's folded "
        "length (hinge at its limit): keeps the law-of-cosines solution off its singular fold. A design "
        "choice (0.1 % of the folded length).")
    ik_straight_clip: float = number(
        0.9999, "unitless",
        "and at most this factor times its straight length: a straight limb has no bend direction, so the "
        "swivels stay defined. A design choice (0.01 % of the limb length).")
    upper_shift_range: tuple = number(
        (0.12, 0.10, 0.12), "leg lengths",
        "half-ranges of the root offset (x, y, z in the body's heading frame) sampled around a solved "
        "seed. A design choice: about the pelvis motion of a standing or bending pose.")
    upper_angle_range: tuple = number(
        (12.0, 25.0, 20.0, 30.0, 15.0, 20.0), "degrees",
        "half-ranges of the pelvis turn (pitch about left, yaw about up, roll about forward) and the "
        "torso's flex/bend/twist sampled around a solved seed. A design choice: about the range of one "
        "motion's keyframes around a reference pose. The pelvis turned in world axes before the pelvis "
        "became yaw @ tilt; on the development pair (facing +X) that sampled pitch 12° and roll 20°, which "
        "the heading frame keeps (measured: pitch 20° / roll 12° gave (d) 2.61 / 4.15 cm, these 2.59 / 3.83).")
    sample_range: float = number(
        0.25, "unitless",
        "half the upper candidates are sampled within this fraction of the upper ranges (close to the "
        "seeds), the rest within the whole ranges (so balance or the rewards can still pull away). "
        "A design choice.")
    sobol_oversampling: int = number(
        4, "unitless",
        "Sobol points drawn per upper candidate wanted (a count, rounded up to a power of 2): the "
        "reachable ones are kept, so most problems keep only reachable candidates. Measured: 4 keeps "
        "every development keyframe's candidates reachable, at 0.06 s less per 7 keyframes than 8.")
    swivel_range: float = number(
        60.0, "degrees",
        "half-range of the swivel candidates around the seed's own bending direction (``SimplifiedBody.solve_limb``). "
        "A design choice.")
    solve_margin: float = number(
        0.0, "unitless",
        "``solve_upper`` brings every targeted axis this fraction of the limb's straight length inside its "
        "reachable shell. 0: just inside (the IK clips above keep the solution regular). A design choice.")
    solve_unit: float = number(
        0.001, "leg lengths",
        "``solve_upper``'s unit of a limb axis's length residual (about 1 mm on an adult). A design choice.")
    solve_max_nfev: int = number(
        20, "unitless",
        "``solve_upper``'s function evaluations at most (a count, scipy's lm). The problem is smooth and "
        "underdetermined, so damped Gauss-Newton steps from the seed reach an exact solution near it: "
        "measured 6.7 evaluations on average (3.2 ms) over 21 lifted/moved seeds of the development "
        "problem, against trf's 20 capped (8.9 ms).")
    solve_stay: float = number(
        1e-3, "per upper range",
        "``solve_upper``'s residual for moving: each parameter over its upper range, times this. The "
        "problem is underdetermined (9 parameters, up to 4 axes), so without it the step along the "
        "solutions is left to the solver's damping, which shrinks as it converges and let the last bits "
        "of noise (scipy's work arrays' memory alignment) move the result by 2.6e-9 from run to run, "
        "7e-7 in the candidates and up to 0.4 rad after the polish. With it: 0 of 70 random problems "
        "differ over 3 runs with the allocator shifted (3 of 30 before; a helper's det3 probe), 8.9 "
        "evaluations a solve (5.9 before). A weight this small costs the axes about a micrometre. The "
        "weight is a design choice; its effect measured as said.")
    fd_step: float = number(
        1e-6, "leg lengths or radians",
        "``solve_upper``'s finite-difference step of the Jacobian, per upper parameter (root offset in leg "
        "lengths, angles in radians). A design choice (about the square root of the float64 epsilon).")
    heading_spread: float = number(
        0.05, "leg lengths",
        "targets closer together than this horizontally (their root-sum-square spread about their centre; "
        "a neutral stance's left-right pair apart) fix no heading of their own: the keyframe borrows one "
        "(``search.Search._borrowed_yaws``), and travel shorter than this gives none. A design choice (about "
        "4 cm on an adult: closer, a 2 mm nudge could turn the body about).")
    place_outlier: float = number(
        0.5, "leg lengths",
        "``place`` leaves out of its fit a target this much farther than the median from where the "
        "reference pose puts its effector (an out-of-reach target). A design choice.")
    limit_rounds: int = number(
        8, "rounds",
        "a seed's joint with several rig limits of other orders or bones is turned into them in turn this "
        "many times at most, until it lies inside them all (``BodyModel.into_limits``; the rig turns it once, "
        "into the last). A design choice: two boxes on a Rigify upper arm (ZXY on the control, XYZ on its "
        "ORG bone) need 2-4.")
    kept: int = number(
        4096, "entries",
        "the trunks and solved seeds a simplified body remembers (``SimplifiedBody.trunk``, ``solve_upper``), "
        "and the tilted seeds a search does, each emptied when past it: a bound on a long drag session's "
        "memory (a few kB an entry). A generate of T keyframes solves about 8 T seeds (5 T for the reference "
        "frames' pose fit at pose_window 2, 3 T for the search: a review's count), so this holds 500 "
        "keyframes' at once. A design choice.")
    tilt_miss: float = number(
        0.001, "leg lengths",
        "a keyframe whose candidates all miss some target by more than this (the best posture's worst limb, "
        "before the polish) also gets a seed placed by a 3-D fit to its targets (``place_tilted``): the "
        "upright placement cannot bring a body lying or upside down within reach. Measured (8 keyframes of "
        "every bundled clip, μ estimated and μ = 0): 0.0 mm at every upright keyframe (never triggers); "
        "50–570 mm at the keyframes of the clips turned upside down that missed (1 mm is 0.0011 leg lengths "
        "on an adult).")
    @property
    def upper_range(self) -> np.ndarray:
        """(9,) half-ranges of the upper parameters: the root offset (leg lengths), then the pelvis
        turn and the torso's flex/bend/twist (radians)."""
        return np.array([*self.upper_shift_range, *np.radians(self.upper_angle_range)])


@documented
class Settings:
    """The search's settings and numbers (``search.Search``; angles in radians). ``upper``, ``swivels``,
    ``k_best``, ``solver`` and ``load`` are the user's choices (the add-on's properties)."""

    upper: int = number(
        24, "unitless",
        "upper (simplified posture) candidates per keyframe (a count). A design choice (the tables "
        "between keyframes grow with its square).")
    swivels: int = number(
        7, "unitless",
        "swivel candidates per targeted limb (a count), spread over ±``HierarchyConfig.swivel_range``. "
        "A design choice (20° apart).")
    solver: str = number(
        "dp", "unitless",
        "\"dp\" (exact value iteration) or \"qlearning\" (the paper's learner). A design choice: value "
        "iteration is the optimum Q-learning converges to (results/bench.md), far faster.")
    posture_weight: float = number(
        100.0, "unitless",
        "weight of the absolute-posture term around q̂ (0 = the paper's reward). Measured: the best on "
        "the development pair (results/evaluation.md).")
    posture_sigma: float = number(
        0.5, "radians",
        "σ of the absolute-posture term. A design choice (a wide Gaussian: stay near q̂, not on it).")
    balance_weight: float = number(
        10.0, "unitless", "weight of the balance cost B_p. A design choice.")
    balance_scale: float = number(
        0.005, "leg lengths",
        "softness of B_p: B_p ≈ 0 this far inside the support polygon, linear outside. A design choice "
        "(about 4 mm on an adult).")
    load: dict | None = number(
        None, "unitless",
        "a load carried at the hands for balance, ``{\"mass\": kg, \"body_mass\": kg}``, or None. The "
        "user's choice.")
    k_best: int = number(
        3, "unitless",
        "alternatives kept per keyframe (a count; also the top postures each keyframe's best sequences "
        "are searched through). A design choice.")
    seed: int = number(0, "unitless", "base random seed: keyframe t samples with seed + t. A design choice.")
    tie_tolerance: float = number(
        1e-9, "unitless",
        "values within this fraction of the best's magnitude (at least 1) are a tie, won by the first "
        "candidate (``search.first_max``): a regenerate's cached tables and a fresh solve's agree to about "
        "1e-13 relative (summation order, BLAS threads), so rounding noise never picks the posture. A design "
        "choice: far above that noise, far below any real difference of the objective (~1e3).")
    use_reference_seed: bool = number(
        True, "unitless",
        "seed the candidates with the reference pose q̂_t (else the neutral stance placed on the "
        "targets: the μ = 0 baseline must not see the reference). A design choice.")
    qlearning_episodes: int = number(
        4000, "unitless",
        "Q-learning episodes (a count). Measured (results/bench.md): 2000 reach the value-iteration "
        "optimum on the 7-keyframe chain, 8000 on the 40-keyframe one.")
    qlearning_alpha: float = number(
        1.0, "unitless", "Q-learning's learning rate: 1 is exact on a deterministic chain (the paper's).")
    qlearning_epsilon: float = number(
        0.8, "unitless", "Q-learning's initial exploration probability ε. A design choice.")
    qlearning_decay: float = number(
        0.95, "unitless",
        "ε decays linearly by this fraction of itself over the episodes (to a twentieth). A design choice.")
    reach_penalty: float = number(
        10.0, "unitless",
        "weight of the squared effector miss (in ``miss_unit``) a limb candidate leaves when joint limits "
        "stop it. A design choice: steep against the rewards (a Gaussian peaks at about 1/σ).")
    miss_unit: float = number(
        0.01, "leg lengths", "unit of that miss (about 9 mm on an adult). A design choice.")
    miss_out_of_reach: float = number(
        5.0, "unitless",
        "a target every candidate misses by more than this many ``miss_unit`` is out of reach: its "
        "penalty gets the low cap, so it does not drag the body off the targets it can meet. "
        "A design choice.")
    miss_cap: float = number(
        100.0, "unitless", "cap of the squared miss, in ``miss_unit``² (a miss of 10 units). A design choice.")
    miss_cap_out_of_reach: float = number(
        1.0, "unitless", "cap of the squared miss of an out-of-reach target, in ``miss_unit``². A design choice.")
    hierarchy: HierarchyConfig = number(
        None, "unitless", "the simplified body's numbers (candidates, IK).", factory=HierarchyConfig)


@documented
class RefineConfig:
    """The continuous polish's numbers (``refine.refine``, ``scipy.optimize.least_squares``)."""

    direction_weight: float = number(
        0.01, "radians",
        "a target direction's residual is its error (unit-vector difference, about the angle) over this: "
        "0.01 rad weighs as much as a position missed by the tolerance. A design choice.")
    yielded_direction_weight: float = number(
        0.1, "radians",
        "a target direction the body cannot hold while it meets every position target is solved again at "
        "this weight before a position counts as out of reach: a 0.1 rad miss weighs what a target missed by "
        "the tolerance does, so positions come first and balance keeps its say. Measured on a helper's case "
        "(115_10's own targets, a left foot pointed straight up at one keyframe): at 0.01 (the "
        "``direction_weight``) the right hand ended 1.0 mm off, named out of reach; at 0.1 every position is "
        "met and the foot's direction is missed by 20.6 deg (1.0: 30.3 deg; 0.03: a hand 1.0 mm off).")
    hold_weight: float = number(
        0.02, "radians",
        "a held direction's (a planted foot's) residual is its error over this: half as stiff as "
        "a target direction. A design choice.")
    accept_angle: float = number(
        0.01, "radians",
        "a pose whose target directions are all within this (and positions within the acceptance) is "
        "returned unchanged. A design choice (= ``direction_weight``).")
    balance_unit: float = number(
        0.05, "leg lengths",
        "the CoM's shortfall below the wanted margin counts in this unit: targets come first (on a 0.85 m "
        "leg a 1 cm shortfall weighs what a target missed by a quarter of the tolerance does). "
        "A design choice.")
    stay: float = number(
        1e-3, "unitless",
        "weight of every DOF's change (radians; translation in leg lengths): the pose moves the least. "
        "A design choice.")
    limit_unit: float = number(
        1e-4, "radians",
        "Levenberg-Marquardt takes no bounds: a DOF past its limit counts in this unit (1e-4 rad weighs "
        "what a target missed by the tolerance does), then the result is clipped (it moves an effector "
        "by about 0.1 mm at most). Measured against trf within the bounds, which polished the "
        "development pair's off-balance keyframe 63 from -0.025 to -0.011 leg lengths of support margin "
        "in 10 evaluations where Levenberg-Marquardt reaches the wanted +0.003 (trf needs 25), and "
        "whose unfinished steps made the turned dance problem's keyframe 4 end 75 mm apart.")
    released_pull: float = number(
        3.0, "unitless",
        "a released (out-of-reach) target's residual where it stands, against 1 for a held target missed "
        "by the tolerance: it pulls harder than balance (so the closest reach points the limb at it) yet "
        "moving it by its whole miss weighs what moving a held target by a few tolerances does, so the "
        "held targets stay met. A design choice.")
    closest_weight: float = number(
        1e-6, "unitless",
        "the closest reach of an out-of-reach target (``refine``'s SLSQP): its directions and every DOF's "
        "change (in their residual units) count this much against its squared distance in leg lengths. A "
        "design choice: they only choose among equally close reaches.")
    max_nfev: int = number(
        25, "unitless",
        "function evaluations (a count) of a pose missing a target or off balance (each is one batched FK "
        "of D + 1 poses). Measured (with trf): 25 met every reachable target of results/reach.md and the "
        "development pair's balance as 40 did, 0.05 s faster per 7 keyframes; it still does with "
        "Levenberg-Marquardt.")
    balance_nfev: int = number(
        20, "unitless",
        "function evaluations of a pose only off balance: a dynamic pose (a step of a walk) may be off "
        "balance by nature, so it gets a short polish; a target it gives up is solved out again with "
        "``max_nfev``. Measured with Levenberg-Marquardt, since the middle swivel is the seed's own limb "
        "(1034e6e): 10 left (c) of scripts/evaluate.py 0.025 units outside the development pair's keyframe "
        "63, 20 balance it (50 and 200 give the same pose); over results/reach.md's default rows 20 leave 4 "
        "of 80 keyframes off balance instead of 9, for 10 % more time (5.3 s against 4.8 s for the ten "
        "clips) and an MPJPE 0.08 cm higher (mean of the ten; a walk's truth is off balance by nature).")
    closest_iterations: int = number(
        50, "unitless",
        "SLSQP iterations (a count, each one batched FK of D + 1 poses) of the closest reach of a released "
        "target. Measured on the development pair with a hand 3 leg lengths ahead, a foot 2.2 leg lengths "
        "above its target and a hand 1.6 above its own (keyframe 36): 50 give the reaches 125 and 500 do "
        "(843.7, 2.2 and 351.4 mm) in 0.5 s a generate; 25 leave the far hand 77 mm farther.")
    closest_settle_iterations: int = number(
        100, "unitless",
        "SLSQP iterations of each of the closest reach's later solves (the directions, then the change, "
        "each within what the one before won). Measured on 115_06 with a hand 3 m ahead, turned 37° and "
        "143°: 50 left the last solve of one facing unconverged, 1.5 mm from the other's; 100 ends both "
        "within 0.002 mm.")
    closest_slack: float = number(
        1.0, "unitless",
        "what the closest reach's later solves may give up of what an earlier one won: this share of the "
        "tolerance off the released targets' reach (in distance), and of accept_angle off the held "
        "directions (in angle), the bounds rounded up to a multiple of it; as much again past those bounds "
        "where SLSQP's last iterate ends. The later solves use it all: the reach ends 0.5-1 mm (one to two "
        "tolerances) farther than the first solve's (115_06, a hand 3 m ahead: 1842.0 -> 1843.0). Measured "
        "(115_06, a hand 3 m ahead, μ = 0 and estimated, turned 37° and 143°): 1 ends the facings within "
        "0.002 mm of each other; 0.1 left them 0.04-1.0 mm apart (the later solves, held tighter, stopped "
        "unconverged and the earlier one's pose stood).")
    steady_iterations: int = number(
        100, "unitless",
        "SLSQP iterations (a count, each one batched FK of D + 1 poses) of the balance solve of a pose the "
        "polish leaves with every target met but the CoM outside the support (``refine``'s ``steady``). "
        "A design choice (as many as the closest reach's later solves).")
    steady_room: float = number(
        0.98, "unitless",
        "the balance solve asks each direction within this fraction of its bound (squared: about 1 % of the "
        "angle) and keeps a result within the bound itself: SLSQP's last iterate ends up to 0.2 % past a "
        "constraint (measured, squared). A design choice.")
    closest_near: float = number(
        0.01, "leg lengths",
        "a closest reach whose held targets all lie within this of theirs is polished from where it is; "
        "farther (a held target out of reach too: measured 0.86-1.95 leg lengths off), from the chosen "
        "pose. A design choice.")
    closest_ftol: float = number(
        1e-9, "unitless",
        "SLSQP's objective tolerance for the closest reach. Measured (a helper's review, 5 unreachable-"
        "target problems): 1e-12 was never met (every call ran its 50 iterations); 1e-9 stops 4 of 9 calls "
        "early with the same reaches.")
    ftol: float = number(1e-4, "unitless", "least_squares' relative cost tolerance. A design choice.")
    start_grid: float = number(
        1e-9, "radians or file units",
        "the polish starts from the searched pose rounded to this grid (``refine.canonical``). The search's "
        "poses carry run-dependent rounding (measured: up to 4e-15 between two generates of one problem in "
        "one process, from numpy's batched kernels), and the closest-reach solve of an out-of-reach target "
        "has flat valleys that amplify it (measured on 15 such dev-pair problems: starts 1e-15 apart ended "
        "up to 130 mm apart). On the grid the same problem polishes bitwise the same unless a DOF lies "
        "within that noise of a grid boundary (about 4e-6 per DOF); the rounding moves an effector by "
        "about 1e-9 leg lengths. A design choice.")
    fd_step: float = number(
        1e-6, "leg lengths or radians",
        "finite-difference step of the Jacobian per DOF (translation in leg lengths, angles in radians). "
        "A design choice (about the square root of the float64 epsilon).")


@documented
class RewardConfig:
    """The reward estimation's numbers (``reward.estimate_sigma``)."""

    jitter: int = number(
        2, "frames",
        "σ is the spread of the displacements between frame pairs within ±jitter frames of the chosen "
        "reference frames: the phase uncertainty of a frame picked by eye. Measured (reward.estimate_sigma): "
        "held-out log-likelihood of 115_10's displacements 272.3 against 67.0 with constant σ_c.")


@documented
class ReferenceConfig:
    """The reference-frame suggestion's numbers (``reference.suggest_reference_frames``). Measured with
    scripts/evaluate_suggestion.py (results/suggestion.md) and on the development pair."""

    time_weight: float = number(
        0.05, "layout-cost units per ln² ratio",
        "weight of the timing prior per keyframe pair, in layout-cost units (mean squared effector "
        "distance in leg lengths²) per squared log span ratio (beyond tempo_slack). 0.05: a span 50 % "
        "longer than the scaled animator's span (ln ratio 0.41) costs 0.0034, as much as every effector "
        "~6 % of a leg length (~5 cm) further off. Layout costs on the dev problem: ~0.001 at the best frames, 0.01–0.1 at "
        "the median frame, so the prior breaks ties between look-alike frames and leaves real pose "
        "differences to the layout. At 0.02 and below the dev targets bunched on the playground clip "
        "(steps of 3–5 frames for 10–15 keyframe frames among far-apart ones); 0.02–0.1 measure the "
        "same on the self-match sweep (97.7–98.0 % within ±5; both measured before tempo_slack). Measured.")
    tempo_slack: float = number(
        0.18, "ln span ratio",
        "a span within this log ratio of the expected one (ln 1.2: 1/1.2–1.2 times it, the local timing takes of one "
        "motion differ by, see band) pays only slack_share of the prior; beyond it the full prior runs on "
        "the excess: time_weight · [(|ln r| − tempo_slack)₊² + slack_share · ln² r]. With the plain "
        "prior (0), a span 31 % shorter than the global scale expected outweighed a layout 2.3× closer: "
        "115_06 against 115_02 took reach-down frame 12 for the 10 its layout and its wrists' phase "
        "give. Measured with 0.1–0.25 (a plateau): the self-match sweep 97.9 → 98.2 % within ±5 "
        "(time-warped takes 93 → 98 %, noisy targets −1 point); the second evaluation pair's (d) over "
        "seeds 0–2 3.92 → 3.65 cm, the development targets with suggested frames 1.96 → 1.85 cm.")
    slack_share: float = number(
        0.1, "unitless",
        "the share of the prior a span within tempo_slack pays: enough to break ties towards the expected "
        "span where layouts are flat (held poses, single targets, resampled clips); 0.03–0.3 measured the "
        "same within 0.7 points on the sweep.")
    band: float = number(
        2.0, "unitless",
        "spans within [e / band, e · band] of the expected span e pay the exact log-ratio prior. 2: takes "
        "of one motion differ in local timing by ~±20 % around the global scale (dev problem: the "
        "hand-picked 115_02 spans are 0.86–1.33 × the 115_10 keyframe spans, around s ≈ 1.1), well "
        "inside (measured); the band's width sets the DP's cost (≈ 1.5 e spans per frame).")
    outside_factor: float = number(
        4.0, "unitless",
        "the flat cost of a span outside the band (``outside_cost``) is this many times the plain "
        "log-ratio prior at the band edge (time_weight · ln² band = 0.024: 0.096, as much as every effector ~30 % of a leg length off), so squeezing keyframes "
        "into one-frame steps must buy a large layout gain. Flat, so the DP's out-of-band transition is "
        "a running minimum (linear in the clip length). A design choice.")
    misfit: float = number(
        0.1, "leg lengths²",
        "a keyframe's reference frame (given or suggested) whose layout cost exceeds the clip's best frame's "
        "for it by more than this is unlike its targets (``reference.misfits``): said, and its heading "
        "is not taken from its fit to them. Measured (each frame at its best yaw; 5, 8 and 12 keyframes "
        "of every bundled clip against its reference and the three walks against each other): 0.111-0.142 "
        "at a walk's last keyframe past a shorter walk's end (its body was placed turned 92-144 deg from "
        "the frame like its targets), at most 0.087 at every other keyframe (0.078 on the playground "
        "against a box lift, the second largest). Measured.")
    s_min: float = number(
        0.25, "clip frames per keyframe frame",
        "smallest searched global time scale s (log-spaced from s_min to s_max in steps of s_step, and no "
        "further than spreads the keyframes over the clip). 1/4–8 covers 24 fps keys on a 120 fps clip "
        "(5×) at 0.6× speed down to 60 fps keys on a 30 fps clip played 2× faster. A design choice.")
    s_max: float = number(8.0, "clip frames per keyframe frame", "largest searched time scale (see s_min). A design choice.")
    s_step: float = number(
        1.1, "unitless",
        "ratio of consecutive searched scales: a 10 % step mis-scales spans by ≤ 5 %, ≤ time_weight · "
        "0.05² per pair. A design choice.")
    coarse_frames: int = number(
        200, "frames",
        "the scale search runs on the clip pooled to at most this many frames (each pooled frame keeps "
        "its block's best layout), then only the best scale ± fine_steps grid steps are aligned at full "
        "resolution. Measured on the sweep: the same within-±5 as searching every scale at full "
        "resolution (97.8 %) at a quarter of the time on the 1305-frame clip (107 -> 28 ms, 5-10 "
        "keyframes).")
    fine_steps: int = number(
        1, "unitless", "scale grid steps either side of the coarse best aligned at full resolution "
        "(see coarse_frames); measured: fine_steps = 0 lost 0.4 points.")
    pose_window: int = number(
        2, "frames",
        "after the alignment, each suggested frame may move within ±pose_window frames (its spans within "
        "tempo_slack of the alignment's) to the frame whose pose, placed on the keyframe's targets and made "
        "to reach them, changes least (``reference.refine_by_pose``): the effector layout is flat over a "
        "held or slow phase, where the timing prior alone decided. The phase uncertainty RewardConfig.jitter "
        "gives a frame (the rewards' σ already assumes ±2); 0 turns it off. Measured: the second evaluation "
        "pair's (d) 3.62 -> 3.34 cm (seeds 0-5 mean 3.68 -> 3.42), the reach rows' default MPJPE mean "
        "10.07 -> 9.76 cm (all rows still within 1 mm), the self-match sweep 98.2 -> 97.8 % within ±5 "
        "(median |error| 0 -> 0.5 frames: a clip against itself fits its own frame only to the retargeting's "
        "few degrees).")
    fits_kept: int = number(
        4096, "entries",
        "the reference poses' changes to meet the targets a generator remembers (``refine_by_pose``'s ``fits``: "
        "5 a moved keyframe), emptied when past it: a bound on a long drag session's memory. A design choice.")
    chunk: int = number(
        2_000_000, "unitless",
        "elements of one in-band window block (scales × rows × spans): bounds the DP's scratch memory "
        "(16 MB of float64) on long clips; a 1305-frame clip with 10 keyframes stays in one block. "
        "A design choice.")
    scale_weight: float = number(
        0.0005, "layout-cost units per ln² s",
        "prior towards s = 1 (the animator's timing in frames, as is) per keyframe pair. Weak on purpose: "
        "frame rates differ (30 fps CMU, 60 fps CC clips, 24 fps scenes), so s = 1 is no strong guess; "
        "0.0005 only decides between near-equal paces (poses held still, single targets). 0.005 cost 16 "
        "points of within-±5 on the 2-effector 0.7× self-matches (their layouts differ by only ~0.0003 "
        "per keyframe) for no measured gain.")

    @property
    def outside_cost(self) -> float:
        """Flat cost (layout-cost units) of a span outside the band."""
        return self.outside_factor * self.time_weight * np.log(self.band) ** 2


@documented
class RetargetConfig:
    """The retargeting's numbers (``retarget``)."""

    up_agreement: float = number(
        0.8, "cosine",
        "``source_up`` reads a clip's world as having another up axis than +Y only when the performer's "
        "standing direction (ankles' midpoint to the top of the torso), averaged over the clip, lies this "
        "close to that axis (mean cosine; 0.8: within about 37°). Measured: 0.92–1.00 along +Y on every "
        "bundled clip (the playground clip's climbing and sitting lowest), 0.995 along +Z on a Z-up "
        "rewrite of 115_02.")
    float_share: float = number(
        0.5, "unitless",
        "the CLI's floor rule warns that neither reading of a root's position channels stands the body on "
        "the floor when the nearer floats by more than this share of the two readings' gap (a CC clip's "
        "lowest joint sits 7-9 units up, its OFFSET 105: never). A design choice.")
    sink_weight: float = number(
        20.0, "unitless",
        "the CLI's floor rule for a root's position channels (``cli._read``): a reading that sinks the body's "
        "lowest point through the floor (beyond the foot contact tolerance) costs this many times its depth, "
        "one that floats it its height, and the cheaper is taken. A body on a stage is possible, one under the "
        "floor is not, but one frame of a foot a little through it must not float the body by its OFFSET. "
        "Measured (CC clips, OFFSET 105 units): 002_04 raised 60 units must read 'add' (+68.7 against -36.5: "
        "a weight above 1.02), its replace-form rewrite 15 units low 'replace' (-6.3 against +98.9: below 64), "
        "and our output of 003_01 raised 60 units, three keyframes of it, 'add' as written (+89.3 against "
        "-15.9, above the uneven terrain's lowest step: above 6.7). 20: about the middle of 6.7-64. A "
        "clip that replaces so stays read 'replace' while sunk less than (OFFSET + weight · tolerance) / "
        "(weight + 2) through the floor: 9.2 units on CC's (a review measured the flip at 9.3).")
    knee_bend: float = number(
        0.05, "leg lengths",
        "``swapped_sides`` counts a frame's knee as bent when it lies this far off its hip-to-ankle line "
        "(0.05: a bend of about 11.5°, past a knee locked back; 0.02, 4.6°, would have counted one: a "
        "review's remark). A design choice.")
    bent_frames: int = number(
        5, "frames",
        "``swapped_sides`` says nothing of a leg with fewer bent frames (a clip standing still). A design "
        "choice.")
    swapped_share: float = number(
        0.9, "unitless",
        "``swapped_sides`` says a clip's left and right are swapped when, for both legs, at least this share "
        "of the frames whose knee bends bend it backwards of the body's forward as named. Measured: 0 % on "
        "every frame of the ten bundled clips (the playground's climbing and sitting, the dance's backbend "
        "included), 100 % on the basketball and a box lift with their left and right names swapped.")
    hinge_bend: float = number(
        0.05, "unitless (sine of the bend)",
        "``hinge_reference`` learns a limb's flexion axis from a clip whose limb bends: the mean, over the "
        "clip, of the limb-plane normals |upper × lower| must reach this (0.05: a limb bent about 3° on "
        "average); a limb bent less keeps the rest pose's convention. A design choice.")


@documented
class BalanceConfig:
    """The balance geometry's numbers (``balance``; the de Leva segment table is data, not tuning)."""

    contact_tolerance: float = number(
        0.05, "leg lengths",
        "a foot point within this of the ground is in contact, and a foot target within this of the "
        "lowest foot target is planted (``hierarchy.planted_feet``). A design choice (about 4 cm on an "
        "adult: a flat foot's heel-to-ball height difference, not a raised foot).")
    pointed_foot: float = number(
        45.0, "degrees",
        "``standing_pose`` reads the feet at rest only where each foot's ankle-to-toe-tip line lies less than "
        "this far below the horizontal (nearer flat than pointed); else at the anatomical neutral. Measured: "
        "the CMU rest's feet 6-9° down (read at rest, as before), a rest with the feet pointed down 90° "
        "(neutral). A design choice between.")
    buffer: float = number(
        0.5, "unitless",
        "half-width of a degenerate support (one point, a line) as a fraction of the contact tolerance. "
        "A design choice.")
    heel_back: float = number(
        0.25, "unitless",
        "the heel estimate lies behind the ankle by this fraction of the ankle-to-toe-tip horizontal "
        "length. A design choice (an estimate: rigs have no heel joint).")
    ball_half_width: float = number(
        0.2, "unitless",
        "half the foot's breadth at the ball, as a fraction of the ankle-to-toe-tip horizontal length "
        "(one flat foot gives a polygon of a plausible width). A design choice.")


@documented
class PipelineConfig:
    """The pipeline's numbers (``pipeline.Generator``); ``pipeline.Options`` is this plus the user's
    problem choices, so ``tolerance_m``, ``accept_m`` and ``sigma_c`` are the user's to change."""

    sigma_c: float = number(
        0.25, "radians",
        "mean σ when estimated; σ when constant. A design choice; the constant σ values tried on the "
        "development pair (0.15–0.6) are in results/evaluation.md.")
    sigma_floor: float = number(
        0.25, "unitless",
        "the smallest estimated σ, as a fraction of σ_c: keeps a still joint from a near-infinite peak. "
        "A design choice.")
    tolerance_m: float = number(
        0.0005, "metres", "effector tolerance: what refinement aims for. A design choice (half a millimetre).")
    accept_m: float = number(
        0.0009, "metres",
        "effector error accepted as met (no refinement, no warning): under the 1 mm a reachable target "
        "must end within, with room for the unit's uncertainty. A design choice.")
    min_margin: float = number(
        0.003, "leg lengths",
        "refinement brings the CoM this far inside the support polygon "
        "(about 3 mm on an adult), so a pose on the edge counts as inside. A design choice.")
    refine_cache: int = number(
        256, "unitless",
        "refined poses kept for re-learning (a count; the cache is cleared beyond it). A design choice: "
        "a few edits' worth of keyframes.")


@documented
class LimitsConfig:
    """The largest inputs the CLI and the readers accept (``bvh``, ``targets``, ``cli``); beyond them
    the input is refused with one line naming the limit, never a hang or an out-of-memory crash.
    Every one is a design choice: far beyond any humanoid character or animation, and small enough
    that the work they allow stays within seconds and a few hundred MB."""

    max_joints: int = number(
        10_000, "joints",
        "joints (End Sites included) in a BVH hierarchy. A design choice: a full-body rig with fingers "
        "and a face has a few hundred; inspect of a 5,000-joint chain takes well under 1 s.")
    max_joint_frames: int = number(
        5_000_000, "joints x frames",
        "frames times joints of a BVH clip (each joint-frame becomes 3x3 rotation matrices in memory): a "
        "31-joint CMU skeleton up to 161,000 frames (45 min at 60 fps). A design choice (about 0.4 GB "
        "per pose array).")
    max_keyframes: int = number(
        1_000, "keyframes",
        "keyframes in a TARGETS.json file. A design choice: each keyframe is one search stage, about a "
        "second.")
    max_span: int = number(
        100_000, "frames",
        "frames from the first keyframe to the last (every one is written): 28 minutes at 60 fps. "
        "A design choice.")
    max_frame: int = number(
        1_048_574, "frames",
        "the largest frame number (keyframe or reference frame): Blender's last frame. A design choice.")
    max_magnitude: float = number(
        1e6, "file units or degrees",
        "the largest absolute number in a BVH file (OFFSET, channel value) or a target coordinate: 1 km "
        "in millimetres, 56 km in CMU units. A design choice (squares and sums stay far from overflow).")
    metres_per_unit: tuple = number(
        (1e-6, 1e3), "metres",
        "the range of --unit, metres per file unit: micrometres to kilometres. A design choice.")
    max_load: float = number(1_000.0, "kg", "the largest --load. A design choice (ten heavy adults).")
    default_body_mass: float = number(
        70.0, "kg",
        "--body-mass's default: the character's mass, which a --load is carried against (only the ratio "
        "counts). A design choice (an adult; de Leva's table is of adults of 61.9-73.0 kg).")
    body_mass: tuple = number(
        (1.0, 1_000.0), "kg",
        "the range of --body-mass: a doll to ten heavy adults (a near-zero mass made the balance residuals "
        "non-finite). A design choice.")
    sigma: tuple = number(
        (1e-4, 10.0), "radians",
        "the range of a constant --sigma: a tenth of a milliradian (σ² stays far from 0) to over three "
        "turns (flat). A design choice.")


@documented
class AddonConfig:
    """The Blender add-on's own numbers (``blender_addon``; core never reads them): what it reports,
    how it reads rigs and targets, how it proposes keyframes and when live mode re-solves."""

    rig_tolerance_mm: float = number(
        1.0, "mm (real)",
        "a deforming bone the rig keeps further than this beyond the core's own error from its target is "
        "reported, with the cause (``solver``). A design choice: the 1 mm a reachable target must end "
        "within.")
    moved_mm: float = number(
        0.01, "mm (real)",
        "a target further than this from where it was read has moved since (``controls.measure_keyframes``: "
        "it follows the pose). A design choice (a hundredth of the 1 mm goal).")
    moved_tolerance: float = number(
        1e-6, "Blender units",
        "a target position that differs from the cached solver's by more than this has moved (regenerate, "
        "live preview). A design choice: far below a drag, above float32 re-evaluation noise (~1e-8).")
    live_delay: float = number(
        0.03, "seconds",
        "quiet after the last target move before live mode re-learns (``live``): short enough not to be "
        "felt (issue 10 asks at most 30 ms), long enough that a drag's stream of depsgraph updates (one per "
        "redraw, about 16 ms apart) makes one solve when the mouse pauses. A design choice.")
    dense_keys: int = number(
        12, "keyed frames",
        "an action keyed at more frames than this is dense (mocap keyed every frame): Setup Targets "
        "proposes fewer keyframes (``setup.setup_targets``). A design choice.")
    proposed_keyframes: int = number(
        8, "keyframes",
        "the keyframes proposed on a dense action without markers, at most, at the motion's extremes. "
        "A design choice.")
    max_samples: int = number(
        600, "frames",
        "a dense action is sampled at most at this many of its keyed frames (evenly) to find its extremes. "
        "A design choice (a 10-minute take sampled once a second).")
    size_warning: float = number(
        2.0, "ratio",
        "a character whose legs are more than this many times longer or shorter than a human's "
        "(``units.LEG_RANGE_M``, metres, in the scene's unit) is warned as likely in the wrong unit "
        "(``problem.size_note``). A design choice: beyond stylised proportions (a toddler, a giant), "
        "within every unit mix-up (the closest, feet read as metres, is 3.3 times).")
    target_size: float = number(
        0.06, "leg lengths",
        "the target empties' display size (``setup``). A design choice (about a hand's size).")
    vertical_tolerance: float = number(
        1e-4, "radians",
        "largest angle between the armature directions the world's vertical projects along (W^-1 z) and "
        "heights grow along (W^T z); beyond it the object's matrix shears the vertical and is refused "
        "(``armature``). A design choice (float32 matrices agree to ~1e-7).")
    locked_range: float = number(
        1e-6, "radians",
        "a Limit Rotation range this narrow locks its axis (``convert``: a hinge's other axes). A design "
        "choice (float32 noise on a 0 limit is ~1e-8).")
    fit_tolerance: float = number(
        1e-7, "armature units",
        "the controls of a generated rig are posed until every body bone is this close to the result, or "
        "the float32 floor of its matrices (``controls.pose_controls``). A design choice.")
    ik_tolerance: float = number(
        1e-6, "armature units",
        "an IK chain's target and pole are placed until its bones are this close to the FK result, or the "
        "float32 floor (``controls.place_ik``). A design choice.")
    max_rounds: int = number(
        8, "rounds",
        "fixpoint rounds of those placements at most (each one rig evaluation or more: ``controls.pose_controls``). A design choice.")
    rig_rounds: int = number(
        12, "bakes",
        "where the rig keeps a deforming bone off a target the baked pose meets (a constraint or driver the "
        "body model does not read), the keyframe is aimed past the target by the rig's miss and baked again, "
        "this many times at most while the worst miss shrinks (``solver._follow_the_rig``). A design choice.")
    aim_least_step: float = number(
        0.25, "steps",
        "an aimed keyframe's step (a share of the secant's move) is halved after a round that left it no closer "
        "or missed a target it had met; below this share it is left at its best round (``solver._follow_the_rig``). "
        "A design choice.")
    aim_rcond: float = number(
        1e-3, "relative singular value",
        "the aims' secant solve (``numpy.linalg.lstsq`` on a keyframe's learnt 3n x 3n gain) drops directions whose "
        "singular value is below this share of the largest: a direction the rig does not pass on (a constraint "
        "holding a bone) gets no aim instead of an unbounded one (``solver._follow_the_rig``). A design choice.")
    cached_references: int = number(
        4, "retargeted references",
        "references kept retargeted (``problem``), the oldest forgotten first: with two characters in a "
        "scene, one kept entry made each one's regenerate retarget the other's reference again (a 1,305-frame "
        "clip: 0.5 s became 9.6 s). A design choice (a few MB).")


#: the default instances, the stages' default arguments
HIERARCHY, REFINE, REWARD = HierarchyConfig(), RefineConfig(), RewardConfig()
REFERENCE, BALANCE, RETARGET = ReferenceConfig(), BalanceConfig(), RetargetConfig()
LIMITS, ADDON = LimitsConfig(), AddonConfig()
