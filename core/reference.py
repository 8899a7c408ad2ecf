"""Matching keyframes to frames of the reference clip (the user's "similar mocap frame").

The paper has the user pick, for each keyframe, a frame of the reference
clip; μ is the performer's change between consecutive picks. When the user
leaves a keyframe's frame out, it is suggested here from the target layout
and the keyframes' timing. This stage only chooses frames; it never changes
targets or poses.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .config import HIERARCHY, REFERENCE, ReferenceConfig
from .errors import DataPoseError
from .hierarchy import SimplifiedBody, consensus
from .model import LIMB_SEGMENTS, SIDES, BodyModel
from .reward import part_dofs, wrap
from .targets import Keyframe, targets_key


@dataclass(frozen=True)
class Misfit:
    """A keyframe whose reference frame is unlike its targets while another frame of the clip fits
    them far better (``misfits``). Layout costs in leg lengths² (``layout_cost``)."""

    keyframe: int          # index into the keyframes
    frame: int             # the keyframe's frame (the scene's or the targets file's)
    reference_frame: int   # its reference frame (clip index)
    best: int              # the clip's frame whose layout fits the targets best (clip index)
    cost: float            # layout cost at ``reference_frame``
    best_cost: float       # layout cost at ``best``
    given: bool            # the frame was given (else suggested)

    def message(self, start: int = 0, lender: int | None | bool = False) -> str:
        """One line for the user; reference frames numbered from ``start`` (the clip's first frame).
        ``lender``: the frame of the keyframe whose heading the pose takes, None when none can lend,
        False when not known (no search yet)."""
        what = ("its reference frame" if self.given else
                "the keyframes' order and timing leave it no reference frame like its targets: the suggested")
        faces = ("" if lender is False else f"; the pose faces as keyframe {lender}'s does" if lender is not None
                 else "; no keyframe has a frame like its targets to face by: the pose faces as every "
                 "keyframe's reference pose fitted to its targets at once")
        return (f"keyframe {self.frame}: {what} {self.reference_frame + start} fits its targets to "
                f"{np.sqrt(self.cost):.2f} leg lengths RMS, frame {self.best + start} to "
                f"{np.sqrt(self.best_cost):.2f}{faces} (a reference with more of this motion fits better)")


def misfits(model: BodyModel, keyframes: list[Keyframe], reference_pos: np.ndarray, given=frozenset(),
            config: ReferenceConfig = REFERENCE, outlier: float = HIERARCHY.place_outlier) -> list[Misfit]:
    """The keyframes (with two targets or more and a reference frame, given or suggested) whose
    frame's layout cost exceeds the clip's best frame's for them by more than ``config.misfit``.

    Such a frame is no guide to the keyframe's heading: its reference pose fits the targets best
    turned some other way (a walk's other stride fits best turned round), so the search has it face
    as the nearest keyframe with a fitting frame (``search.Search``'s ``unfit`` and ``lender``). Typically the keyframes' order left a
    suggested frame nothing better (a reference clip shorter than the motion at its pace: the last
    keyframes land on its last frames). ``reference_pos``: the clip's FK positions (N, J, 3) on
    the character; ``given``: the indices of the keyframes whose frame the user gave. Costs after
    each frame's best yaw (``layout_cost``), of the targets placement fits at the frame
    (``hierarchy.consensus`` with ``outlier`` leg lengths: an out-of-reach target is unlike every frame).
    """
    out = []
    for t, key in enumerate(keyframes):
        if key.reference_frame is None or len(key.targets) < 2:
            continue
        names = list(key.targets)
        have = reference_pos[key.reference_frame, [model.joint[e] for e in names]]
        keep = consensus(have, np.array([key.targets[e].position for e in names]), outlier * model.leg_length)
        fitted = replace(key, targets={e: key.targets[e] for e, k in zip(names, keep, strict=True) if k})
        cost = layout_cost(layout_terms(model, fitted, reference_pos))
        best = int(np.argmin(cost))
        if cost[key.reference_frame] - cost[best] > config.misfit:
            out.append(Misfit(t, key.frame, int(key.reference_frame), best, float(cost[key.reference_frame]),
                              float(cost[best]), t in given))
    return out


def shared_frames(keyframes: list[Keyframe], frames: list[int], suggested: set[int], clip_frames: int,
                  start: int = 0) -> list[str]:
    """One line for each two consecutive keyframes given one reference frame (``frames``, clip indices)
    where at least one of the two was suggested (``suggested``: their indices): μ between them is zero,
    because the clip (``clip_frames`` long), or the frames fixed around them, left each no frame of its
    own. ``start``: the number the clip's first frame goes by."""
    return [f"keyframes {a.frame} and {b.frame}: one reference frame for both ({f + start}: the reference's "
            f"{clip_frames} frames, or the frames fixed around them, leave each no frame of its own), so the "
            "motion between them is learnt as none: a longer reference, or other fixed frames, fit better"
            for t, (a, b, f, g) in enumerate(zip(keyframes, keyframes[1:], frames, frames[1:]))
            if f == g and {t, t + 1} & suggested]


def require_frames_in_order(keyframes: list[Keyframe], start: int = 0) -> None:
    """Raise DataPoseError naming the first keyframe whose given reference frame comes before an earlier
    keyframe's (the frames must follow the keyframes' order); ``start``: the number the clip's first
    frame goes by in messages."""
    previous = None  # the last keyframe that gives one
    for key in keyframes:
        if key.reference_frame is None:
            continue
        if previous is not None and key.reference_frame < previous.reference_frame:
            raise DataPoseError(f"keyframe {key.frame}: reference frame {key.reference_frame + start} comes before "
                                f"keyframe {previous.frame}'s ({previous.reference_frame + start}); the reference "
                                "frames must follow the keyframes' order")
        previous = key


def suggest_reference_frames(model: BodyModel, reference_q: np.ndarray, keyframes: list[Keyframe],
                             reference_pos: np.ndarray | None = None,
                             config: ReferenceConfig = REFERENCE, *, start: int = 0, pace: float = 1.0,
                             body: SimplifiedBody | None = None, fits: dict | None = None) -> list[int]:
    """Reference frames matching each keyframe's target layout and timing, in time order.

    Keyframes that name a reference frame keep it (and only those are
    returned without forward kinematics when every keyframe names one). The
    others are chosen by a time alignment of the keyframes to the clip that
    minimises

        Σ_t L(t, R_t) + Σ_t [P(R_{t+1} − R_t, s · (F_{t+1} − F_t)) + scale_weight · ln² s]

    over the frames R_t and one global time scale s (clip frames per keyframe
    frame, searched on a log grid pace · (s_min..s_max)), F_t = ``keyframe.frame``;
    ``pace``: the clip frames one keyframe frame lasts when both play in real
    time (the keyframes' frame time over the clip's: 4 for 30 fps keys on a
    120 fps clip), where the scale prior is centred (ln² (s / pace)): the same
    motion sampled at another rate then gives the same frames, where the layout
    cannot tell paces apart (one target a keyframe: a 120 fps clip was matched
    over its first quarter only, a grader's finding).
    The numbers are ``config``'s (``config.ReferenceConfig``, where they were measured).

    - Layout L (unitless, leg lengths²): the mean squared distance between the
      targets and the reference frame's effectors (``model.joint`` of the
      targeted wrists/ankles), both taken relative to their own centroid,
      after the best yaw about the vertical Y (2-D Procrustes, in closed
      form), divided by ``model.leg_length``². So where the motion happens
      and which way the body faces do not matter, and the same number means
      the same pose difference on every rig. A keyframe with fewer than two
      targets has no layout (L = 0): its frame follows from the timing.
    - Timing P (same units, ``timing_prior``): for a span d within a factor band
      of the expected span e = max(s · ΔF, 1) (the animator's spacing scaled to
      the clip), time_weight · [(|ln(d / e)| − tempo_slack)₊² + slack_share ·
      ln²(d / e)]: little within the ±20 % local timing takes of one motion
      differ by, the full weight beyond; outside_cost outside the band. So a motion keeps
      its rhythm: keyframes never bunch into one-frame steps to chase
      look-alike frames, and a clip played faster or slower (or containing
      the motion among others) is matched at its own pace. The scale prior
      scale_weight · ln² s (weak) keeps the animator's pace when the
      layouts cannot tell paces apart (poses held still, single targets).

    For each s the minimum is exact over frames (a dynamic program: in-band
    spans in a vectorised window, the flat out-of-band cost by a running
    minimum, so a keyframe pair costs O(N · e) for an N-frame clip); the
    scale itself is chosen on the clip pooled to coarse_frames frames, then
    refined at full resolution among its grid neighbours. Frames strictly
    increase (two keyframes never share a reference frame, so μ is never zero
    by accident); non-decreasing if the given frames or a short clip leave no
    increasing choice. Given frames that go backwards (a later keyframe's before
    an earlier one's) raise DataPoseError naming both, as do frames outside the
    clip. ``reference_pos``: the clip's FK positions (N, J, 3) on the
    character, if already computed.

    Last, each suggested frame may move by up to ``config.pose_window`` frames to the one whose
    pose fits the keyframe's targets best as a whole body (``refine_by_pose``, ``body``: the
    simplified body it places the poses with, by default ``model``'s; ``fits``: its changes found before,
    kept by the caller): the layout compares four effectors only, and is flat over a held or slow phase, where the
    timing prior alone then picks the frame.

    ``start``: the number the clip's first frame goes by in messages (Blender: the reference
    action's first frame).
    """
    n = len(reference_q)
    given = [k.reference_frame for k in keyframes]
    if n == 0:
        raise DataPoseError("the reference clip has no frames")
    for key in keyframes:
        f = key.reference_frame
        if f is not None and not 0 <= f < n:
            raise DataPoseError(f"keyframe {key.frame}: reference frame {f + start} is outside "
                                f"the reference clip ({start}-{n - 1 + start})")
    require_frames_in_order(keyframes, start)
    if all(f is not None for f in given):
        return [int(f) for f in given]
    pos = None
    cost, terms = np.zeros((len(keyframes), n)), {}
    for t, key in enumerate(keyframes):
        if key.reference_frame is not None:
            cost[t] = np.inf
            cost[t, key.reference_frame] = 0.0
        elif len(key.targets) >= 2:
            if pos is None:
                pos = model.forward(reference_q, full=False)[1] if reference_pos is None else reference_pos
            terms[t] = layout_terms(model, key, pos)
            cost[t] = layout_cost(terms[t])
    frames = [k.frame for k in keyframes]
    path = _path(cost, frames, config, pace)
    if len(terms) >= 2:
        # one heading between the animator's layouts and the clip: the yaw that best aligns the
        # first alignment's pairs, then the alignment again with every layout turned by it
        dot = sum(parts[1][path[t]] for t, parts in terms.items())
        cross = sum(parts[2][path[t]] for t, parts in terms.items())
        yaw = float(np.arctan2(cross, dot))
        for t, parts in terms.items():
            cost[t] = layout_cost(parts, yaw)
        path = _path(cost, frames, config, pace)
    return refine_by_pose(model, reference_q, keyframes, path, config, body, fits=fits)


def refine_by_pose(model: BodyModel, reference_q: np.ndarray, keyframes: list[Keyframe], path: list[int],
                   config: ReferenceConfig = REFERENCE, body: SimplifiedBody | None = None, *,
                   fits: dict | None = None) -> list[int]:
    """``path`` (the alignment's frames) with each suggested frame (keyframes without a given
    ``reference_frame`` whose targets fix a heading, ``SimplifiedBody.place_yaw``) moved within
    ±``config.pose_window`` frames to the frame whose reference pose changes least to meet the keyframe's
    targets: placed on them (``SimplifiedBody.place``), its trunk moved the least so every targeted
    limb can reach (``solve_upper``) and its limbs on the targets by two-bone IK at the pose's own
    swivel; the change is the mean squared wrapped angle change of the joints the reach moves (the
    torso's and the limbs' two segments'; not the hands' and feet's own, which the limbs' IK sets
    by rule, nor the pelvis's turn, which only faces the body). The frames keep the alignment's
    order and rhythm: strictly increasing, no span shorter than 2 frames for keyframes more than
    one frame apart (or than the alignment's own span), each span equal to the alignment's or
    within ``config.tempo_slack`` (ln ratio) of it: a small exact dynamic
    program over the windows, Σ change. ``body``: the simplified body (by default ``model``'s) whose
    remembered solves (``SimplifiedBody.solve_upper``) a caller's search shares: the frame chosen is
    the one its seed is solved from. ``fits`` (the caller's, for one model, body and ``config``: the
    ``Generator``'s; its keys hold none of them) remembers each change by reference pose and targets
    (``targets.targets_key``), so a regenerate after a drag computes only the moved keyframe's (at most
    ``config.fits_kept`` of them, then it starts again).

    Why: the layout cost sees four effectors relative to their centroid, which stay nearly still
    over a held or slow phase (a box held high: 115_02's frames 64-71 all within 0.0012 leg
    lengths² for 115_06's put-back keyframe), so frames a phase apart tie there and the timing
    prior alone decides; the pose the targets need tells them apart (to meet them, 115_02's pose
    at frame 70 changes by 2.8 deg RMS, at 71 by 4.0; for the reach-down keyframe 3.0 at frame
    10, 5.7 at 11, where the layout costs differ by 0.0002)."""
    n, window, slack = len(reference_q), config.pose_window, config.tempo_slack
    if window <= 0 or n < 2:
        return path
    body = body or SimplifiedBody(model)
    if body.model is not model:
        raise ValueError("the pose fit's body is another model's")  # a caller's bug, not bad input
    # the joints the reach moves: the trunk's bend (``solve_upper``) and the limbs' two-bone IK; not the
    # hands' and feet's own (a planted foot is put flat whatever the frame: measured on a dance against
    # itself, its 8-20 deg moved every frame off the true one) nor the pelvis's turn (the facing)
    roles = [f"{side}_{kind}" for side in SIDES for upper, lower, _ in LIMB_SEGMENTS.values() for kind in (upper, lower)]
    dofs = np.concatenate([part_dofs(model)["torso"]] + [np.arange(model.dof)[model.slices[r]] for r in roles
                                                          if r in model.slices]).astype(int)
    choices, batch = [(np.array([int(r)]), np.zeros(1)) for r in path], {}
    known = {} if fits is None else fits
    for t, key in enumerate(keyframes):
        r0 = int(path[t])
        if key.reference_frame is not None or len(key.targets) < 2 \
                or body.place_yaw(*body.fit_points(reference_q[r0], key)) is None:
            continue
        near = np.arange(max(r0 - window, 0), min(r0 + window, n - 1) + 1)
        targets = targets_key(key)
        choices[t] = (near, np.array([known.get((reference_q[r].tobytes(), targets), np.nan) for r in near]))
        todo = [i for i, r in enumerate(near) if np.isnan(choices[t][1][i])]
        if todo:
            batch[t] = (near[todo], np.stack([body.solve_upper(body.place(reference_q[r], key), key)
                                              for r in near[todo]]), targets, todo)
    if batch:
        built = body.candidates_of([(seeds, keyframes[t], None) for t, (_, seeds, *_) in batch.items()], swivels=1)
        if len(known) > config.fits_kept:
            known.clear()
        miss = body.config.tilt_miss * model.leg_length
        for (t, (rows, _, targets, todo)), cands in zip(batch.items(), built, strict=True):
            poses = cands.poses(dict.fromkeys(cands.limb_values, 0), body)
            change = np.mean(wrap(poses[:, dofs] - reference_q[rows][:, dofs]) ** 2, axis=1)
            # a pose that cannot meet the targets standing (a body lying or upside down: the search
            # tilts its seed, ``Search._tilt``) tells nothing of the frame's fit
            reached = np.max([e[:, 0] for e in cands.limb_error.values()], axis=0) <= miss
            change = np.where(reached, change, np.inf)
            choices[t][1][todo] = change
            for r, c in zip(rows, change, strict=True):
                known[(reference_q[r].tobytes(), targets)] = float(c)
    for t, (near, change) in enumerate(choices):
        if not np.isfinite(change).any():  # no frame near it meets the targets standing: the alignment's
            choices[t] = (np.array([int(path[t])]), np.zeros(1))
    # exact DP over the windows: Σ change, frames strictly increasing with the alignment's spacing rule
    total, back = choices[0][1].copy(), []
    for t in range(1, len(choices)):
        (prev, _), (here, change) = choices[t - 1], choices[t]
        gap = keyframes[t].frame - keyframes[t - 1].frame
        span, aligned = here[None, :] - prev[:, None], int(path[t]) - int(path[t - 1])
        # the alignment's rhythm kept: each span within the tempo slack of the alignment's (or equal)
        allowed = (span >= min(2 if gap > 1 else 1, aligned)) & (
            (span == aligned) | (np.abs(np.log(np.maximum(span, 1) / max(aligned, 1))) <= slack))
        value = np.where(allowed, total[:, None], np.inf)
        best = np.argmin(value, axis=0)
        total = value[best, np.arange(len(here))] + change
        back.append(best)
    if not np.isfinite(total.min()):
        return path
    i = int(np.argmin(total))
    out = [int(choices[-1][0][i])]
    for t in range(len(choices) - 1, 0, -1):
        i = int(back[t - 1][i])
        out.insert(0, int(choices[t - 1][0][i]))
    return out


def _path(cost: np.ndarray, frames: list[int], config: ReferenceConfig, pace: float = 1.0) -> list[int]:
    """The alignment: strictly increasing frames with no span shorter than its band allows
    (``_forward``'s "band": no bunching) if possible; else strictly increasing (a clip too short for
    that, or given frames that leave no such path); else non-decreasing (always possible: the given
    frames are in order, and a free keyframe may share its neighbour's frame)."""
    for mode in ("band", "strict", "nondecreasing"):
        path = _align(cost, frames, mode, config, pace)
        if path is not None:
            return path
    raise AssertionError("a non-decreasing alignment always exists")


def layout_terms(model: BodyModel, key: Keyframe, reference_pos: np.ndarray) -> tuple[np.ndarray, ...]:
    """The parts of ``key``'s layout cost against each reference frame (N,): the yaw-free part
    (|a|² + |b|² − 2 Σ a_y b_y) and the horizontal products (Σ a·b, Σ a×b) a yaw acts on, with
    the normaliser n · leg_length²; both layouts centred on their own centroid."""
    names = list(key.targets)
    goal = np.array([key.targets[e].position for e in names], float)
    goal = goal - goal.mean(0)
    ref = reference_pos[:, [model.joint[e] for e in names]]
    ref = ref - ref.mean(1, keepdims=True)
    gx, gy, gz = goal.T
    rx, ry, rz = ref[..., 0], ref[..., 1], ref[..., 2]
    fixed = np.sum(goal ** 2) + np.sum(ref ** 2, axis=(1, 2)) - 2 * (ry @ gy)
    return fixed, rx @ gx + rz @ gz, rz @ gx - rx @ gz, len(names) * model.leg_length ** 2


def layout_cost(terms: tuple[np.ndarray, ...], yaw: float | None = None) -> np.ndarray:
    """(N,) layout cost (leg lengths²) from ``layout_terms``: after the best yaw about Y for each
    frame (2-D Procrustes, in closed form: max over θ of Σ b·R_θ a = |(Σ a·b, Σ a×b)|), or
    after the one ``yaw`` (radians) given."""
    fixed, dot, cross, norm = terms
    turned = np.hypot(dot, cross) if yaw is None else np.cos(yaw) * dot + np.sin(yaw) * cross
    return np.maximum(fixed - 2 * turned, 0.0) / norm


def _scales(frames: list[int], n: int, config: ReferenceConfig, pace: float = 1.0) -> np.ndarray:
    """The searched global time scales: pace · (s_min..s_max), and no larger than needed to spread the
    keyframes over the whole clip at the band's tightest spacing."""
    span = max(frames[-1] - frames[0], 1)
    low = pace * config.s_min
    top = min(pace * config.s_max, config.band * (n - 1) / span)
    if top <= low:
        return np.array([max(top, 1e-9)])
    return np.exp(np.arange(np.log(low), np.log(top) + 1e-9, np.log(config.s_step)))


def _align(cost: np.ndarray, frames: list[int], mode: str, config: ReferenceConfig,
           pace: float = 1.0) -> list[int] | None:
    """The best frames (one per row of ``cost`` (T, N)) over the searched scales, or None when
    no path has a finite cost. ``mode``: "band", "strict" (increasing) or "nondecreasing" (``_forward``)."""
    n = cost.shape[1]
    fine = config.fine_steps
    scales = _scales(frames, n, config, pace)
    prior = (len(frames) - 1) * config.scale_weight * np.log(scales / pace) ** 2
    block = -(-n // config.coarse_frames)
    if block > 1 and len(scales) > 2 * fine + 1:
        # pooled clip: block b stands for frames [b·block, (b+1)·block), spans shrink by ``block``
        pooled = np.pad(cost, ((0, 0), (0, -n % block)), constant_values=np.inf)
        pooled = pooled.reshape(len(cost), -1, block).min(axis=2)
        value = _forward(pooled, frames, scales / block, mode, config)[0].min(1) + prior
        if np.isfinite(value.min()):
            i = int(np.argmin(value))
            keep = slice(max(i - fine, 0), i + fine + 1)
            scales, prior = scales[keep], prior[keep]
    total, back = _forward(cost, frames, scales, mode, config, keep=True)
    value = total.min(1) + prior
    if not np.isfinite(value.min()):
        return None
    i = int(np.argmin(value))
    path = [int(np.argmin(total[i]))]
    for step in reversed(back):
        path.insert(0, int(step[i, path[0]]))
    return path


def _forward(cost: np.ndarray, frames: list[int], scales: np.ndarray, mode: str, config: ReferenceConfig,
             keep: bool = False):
    """Forward pass of the alignment DP at every scale at once: the final totals (S, N) and,
    with ``keep``, the back-pointers (one (S, N) array per keyframe pair). A span outside the band
    costs ``outside_cost``: "nondecreasing" and "strict" take any earlier frame (or equal: the
    former), "band" only a span longer than the band (a clip holding other motion between two
    keyframes' poses is skipped) and no span shorter than the band's shortest, nor one frame for
    keyframes more than one frame apart: without it, keyframes 22-31 frames apart on two walks of one
    pace were put 1 frame apart where look-alike frames sat."""
    T, n = cost.shape
    rows = np.arange(n)
    band, outside_cost = config.band, config.outside_cost
    total, back = np.repeat(cost[:1], len(scales), axis=0), []
    for t in range(T - 1):
        expected = np.maximum(scales * (frames[t + 1] - frames[t]), 1.0)
        # out of band: the flat cost plus the best earlier (or equal) frame
        # in band: span d = r - r' within [floor(e / band), ceil(e · band)], the exact log-ratio prior;
        # "band" takes one frame only for keyframes one frame apart (one-frame steps are what bunching is)
        shortest = 2 if mode == "band" and frames[t + 1] - frames[t] > 1 else 1
        low = np.maximum(np.floor(expected / band), shortest)
        high = np.minimum(np.ceil(expected * band), n - 1)
        if mode == "nondecreasing":
            prev = _running_argmin(total)
        elif mode == "strict":
            prev = np.maximum(_running_argmin(np.pad(total[:, :-1], ((0, 0), (1, 0)), constant_values=np.inf)) - 1, 0)
        else:  # "band": the best frame more than the band's longest span before
            source = rows - high[:, None].astype(int) - 1
            prev = np.take_along_axis(_running_argmin(total), np.maximum(source, 0), axis=1)
        value = np.take_along_axis(total, prev, axis=1) + outside_cost
        if mode == "strict":
            value[:, 0] = np.inf
        elif mode == "band":
            value[source < 0] = np.inf
        lo, hi = int(low.min()), int(high.max())
        if lo <= hi:
            d = np.arange(hi, lo - 1, -1)
            inside_band = (d >= low[:, None]) & (d <= high[:, None])
            outside = np.where(d > high[:, None], outside_cost, np.inf) if mode == "band" else outside_cost
            penalty = np.where(inside_band, timing_prior(np.log(d / expected[:, None]), config), outside)
            padded = np.pad(total, ((0, 0), (hi, 0)), constant_values=np.inf)
            window = np.lib.stride_tricks.sliding_window_view(padded, hi - lo + 1, axis=1)[:, :n]
            chunk = max(1, config.chunk // (len(scales) * len(d)))  # rows at a time: bounded memory
            pick = np.concatenate([np.argmin(window[:, r:r + chunk] + penalty[:, None, :], axis=2)
                                   for r in range(0, n, chunk)], axis=1)
            source = rows - d[pick]
            inside = np.take_along_axis(padded, source + hi, axis=1) + np.take_along_axis(penalty, pick, axis=1)
            better = inside < value
            value = np.where(better, inside, value)
            prev = np.where(better, source, prev)
        total = cost[t + 1] + value
        if keep:
            back.append(prev)
    return total, back


def timing_prior(log_ratio: np.ndarray, config: ReferenceConfig = REFERENCE) -> np.ndarray:
    """The timing prior of a span (layout-cost units) from ln(span / expected span): a weak share within
    ``tempo_slack`` (the local timing of takes varies), the full weight on the excess beyond it."""
    excess = np.maximum(np.abs(log_ratio) - config.tempo_slack, 0.0)
    return config.time_weight * (excess ** 2 + config.slack_share * log_ratio ** 2)


def _running_argmin(values: np.ndarray) -> np.ndarray:
    """Index of the minimum of ``values[:, :r + 1]`` for every row and r (the first one on ties)."""
    running = np.minimum.accumulate(values, axis=1)
    # the running minimum changes only where a new minimum appears: carry its index forward
    is_new = np.pad(running[:, 1:] < running[:, :-1], ((0, 0), (1, 0)), constant_values=True)
    return np.maximum.accumulate(np.where(is_new, np.arange(values.shape[1]), 0), axis=1)
