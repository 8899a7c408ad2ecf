"""Matching keyframes to frames of the reference clip (the user's "similar mocap frame").

The paper has the user pick, for each keyframe, a frame of the reference
clip; μ is the performer's change between consecutive picks. When the user
leaves a keyframe's frame out, it is suggested here from the target layout.
This stage only chooses frames; it never changes targets or poses.
"""

from __future__ import annotations

import numpy as np

from .model import BodyModel
from .targets import Keyframe


def suggest_reference_frames(model: BodyModel, reference_q: np.ndarray, keyframes: list[Keyframe],
                             reference_pos: np.ndarray | None = None) -> list[int]:
    """Reference frames matching each keyframe's target layout, in time order.

    Cost of pairing keyframe t with reference frame r: squared distance
    between the targets and the reference's effectors, both taken relative to
    their own centroid (so where the motion happens does not matter). A
    dynamic program picks increasing frames (a motion moves on: two
    keyframes never share a reference frame, so μ is never zero by accident)
    minimising the total cost; non-decreasing if the given frames or a short
    clip leave no increasing choice. Keyframes that already name a reference
    frame keep it. ``reference_pos``: the clip's FK positions, if computed.
    """
    pos = model.forward(reference_q)[1] if reference_pos is None else reference_pos
    cost = np.zeros((len(keyframes), len(reference_q)))
    for t, key in enumerate(keyframes):
        if key.reference_frame is not None:
            cost[t] = np.where(np.arange(len(reference_q)) == key.reference_frame, 0.0, np.inf)
            continue
        names = list(key.targets)
        if names:
            goal = np.array([key.targets[n].position for n in names])
            ref = pos[:, [model.joint[n] for n in names]]
            cost[t] = np.sum(((ref - ref.mean(1, keepdims=True)) - (goal - goal.mean(0))) ** 2, axis=(1, 2))
    frames = _monotone_path(cost, strict=True)
    return frames if frames is not None else _monotone_path(cost, strict=False)


def _monotone_path(cost: np.ndarray, *, strict: bool) -> list[int] | None:
    """Frames (one per row of ``cost`` (T, R)) minimising the summed cost, increasing
    (``strict``) or non-decreasing; None when no such path has a finite cost."""
    total, back = cost[0].copy(), []
    for t in range(1, len(cost)):
        # best[r] = the best frame for keyframe t-1 that may precede frame r
        best = np.zeros(len(total), int)
        for r in range(1, len(total)):
            candidate = r - 1 if strict else r
            best[r] = candidate if total[candidate] < total[best[r - 1]] else best[r - 1]
        before = total[best]
        if strict:
            before[0] = np.inf  # nothing precedes the first frame
        back.append(best)
        total = cost[t] + before
    if not np.isfinite(total.min()):
        return None
    frames = [int(np.argmin(total))]
    for best in reversed(back):
        frames.insert(0, int(best[frames[0]]))
    return frames
