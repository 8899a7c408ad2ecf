"""Keyframe interpolation in the body model's DOF space.

``interpolate_keyframes`` fills every frame between sparse keyframe poses
(model DOF vectors ``q``, see ``model``) so an animator's blocking, or a
solver's keyed poses, becomes a dense clip.

Method
------
1. **Unwrap unlimited angles along the keyframes** (the root's rotation).
   Each step from one key to the next is the *wrapped* difference in
   (-pi, pi], accumulated from the first key, so a heading keyed at +179 deg
   then -179 deg travels the 2 deg through +-180 deg, never the 358 deg
   through 0. A limited joint is not unwrapped: it moves inside its range
   (an arm elevation keyed at +150 deg then -120 deg goes down through 0,
   not "the short way" over the top through its limit). The root's
   translation, in file units, is taken in the first keyframe's heading
   frame (``BodyModel.heading``, given a model): a cubic per axis is not
   rotation-invariant (its slope limits act on each axis), so in world axes
   a problem turned by 37 deg about the vertical moved the in-between
   frames by up to 83 mm; in the body's own frame it turns with the body.
2. **Shape-preserving monotone cubic per DOF** over frame times
   (``scipy.interpolate.PchipInterpolator``, Fritsch-Carlson slopes): C1
   smooth, and on every key interval monotone between the two keys, so it
   never overshoots them. A DOF therefore never leaves the range spanned by
   its two neighbouring keyframes, and so never passes a joint limit the
   keyframes respect (unlike a natural or Catmull-Rom spline, which bulges
   past the keys). Two keyframes degenerate to linear interpolation.
3. **Guards.** Each in-between value is clipped to its bracketing keys' range
   (exact arithmetic guard for step 2), then to the joint limits, then angles
   are wrapped back to (-pi, pi]. Keyframe rows are returned exactly as given.

4. **Planted feet** (``hold_planted_feet``, the pipeline's last step): a foot
   planted at one place at two consecutive keyframes is held on the blend of
   its two positions in the frames between, its leg re-solved by two-bone IK;
   per-DOF interpolation moves the body above it, so it slid and sank.

Why not quaternion slerp per joint: the model's DOF are anatomical
swing-twist components (rotation-vector components about body axes) whose
limits are boxes in that space, and hinges (elbow, knee) are 1-DOF. Any
in-between of box-bounded values stays in the box, so interpolating the DOF
keeps every in-between pose inside the limits and keeps hinges hinges (the
forearm only ever turns about its hinge axis). Slerping each joint's
rotation instead follows the shortest arc on SO(3), which between two legal
swing-twist poses can leave the box (e.g. mix swing into twist), add
off-axis rotation to a hinge, and would need re-projection onto the model
afterwards; and it interpolates only pairwise (no C1 continuity across
keys) unless replaced by a squad-type spline, which again overshoots.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

from . import balance
from .config import LIMITS
from .errors import DataPoseError
from .hierarchy import LIMBS, SimplifiedBody, planted_feet
from .model import BodyModel
from .reward import wrap as wrap_angle
from .rotations import normalize
from .targets import Keyframe

TWO_PI = 2.0 * np.pi


def _check_frames(frames) -> np.ndarray:
    f = np.asarray(frames)
    if f.ndim != 1:
        raise ValueError(f"frames must be a 1-D sequence of frame numbers, got shape {f.shape}")
    if len(f) == 0:
        raise ValueError("frames is empty: at least one keyframe is needed")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.number) or np.issubdtype(f.dtype, np.complexfloating):
            raise ValueError(f"frames must be integers, got dtype {f.dtype}")
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise ValueError("frames must be whole frame numbers (integers)")
    beyond = f[np.abs(f.astype(float)) > LIMITS.max_frame]
    if len(beyond):
        raise DataPoseError(f"a keyframe at frame {beyond[0]:.0f} is beyond the frames an animation may "
                            f"have (-{LIMITS.max_frame} to {LIMITS.max_frame}, Blender's): move it within")
    f = f.astype(np.int64)
    if f[-1] - f[0] > LIMITS.max_span:
        raise DataPoseError(f"frames {f[0]} to {f[-1]} span more than {LIMITS.max_span} frames "
                            "(config.LimitsConfig.max_span)")
    steps = np.diff(f)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise ValueError(f"frames must be strictly increasing: frames[{i}] = {f[i]} is followed by "
                         f"frames[{i + 1}] = {f[i + 1]}")
    return f


def _limit(value, name: str, d: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (d,)) if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if arr.shape != (d,):
        raise ValueError(f"{name} must have shape ({d},) to match q_keys' {d} DOF, got {arr.shape}")
    return arr


def interpolate_keyframes(frames, q_keys, model: BodyModel | None = None, *, lower=None, upper=None,
                          angular=None) -> np.ndarray:
    """Every frame's DOF vector from the first keyframe to the last.

    Args:
        frames: (T,) integer frame numbers of the keys, strictly increasing.
        q_keys: (T, D) model DOF vectors at those frames (``q[:, :3]`` root
            translation in file units, then angles in radians).
        model: the body model; gives the default limits and requires
            ``D == model.dof``.
        lower, upper: (D,) limits (or scalars) overriding the model's;
            ``+-inf`` = unlimited. Without a model and without these, nothing
            is clipped.
        angular: (D,) bools, which DOF are angles (unwrapped and wrapped to
            (-pi, pi]); default the DOF layout's: every column but the first
            three (root translation).

    Returns:
        (frames[-1] - frames[0] + 1, D) array; row ``i`` is frame
        ``frames[0] + i``; keyframe rows equal ``q_keys`` exactly.

    See the module docstring for the method (angle unwrapping, then a
    monotone PCHIP cubic per DOF, then limit clipping and wrapping).

    Raises:
        ValueError: frames not 1-D integers strictly increasing, ``q_keys``
            not (len(frames), D) finite numbers, ``D`` not the model's DOF, or
            limits / ``angular`` of the wrong shape.
    """
    f = _check_frames(frames)
    q = np.asarray(q_keys, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"q_keys must be a 2-D (keyframes, DOF) array, got shape {q.shape}")
    if q.shape[0] != len(f):
        raise ValueError(f"q_keys has {q.shape[0]} rows but frames has {len(f)} keyframes (shape mismatch)")
    d = q.shape[1]
    if model is not None and d != model.dof:
        raise ValueError(f"q_keys has {d} DOF columns but the model has {model.dof} (shape mismatch)")
    if not np.all(np.isfinite(q)):
        raise ValueError("q_keys contains NaN or infinite values")
    lo = _limit(lower if lower is not None else (model.lower if model is not None else -np.inf), "lower", d)
    hi = _limit(upper if upper is not None else (model.upper if model is not None else np.inf), "upper", d)
    if np.any(lo > hi):
        raise ValueError(f"lower > upper for DOF {np.flatnonzero(lo > hi).tolist()}")
    if angular is None:
        ang = np.arange(d) >= 3
    else:
        ang = np.asarray(angular, dtype=bool)
        if ang.shape != (d,):
            raise ValueError(f"angular must have shape ({d},) to match q_keys' {d} DOF, got {ang.shape}")

    # 1. unwrap angles along the keys: each step is the wrapped difference; u_k = q_k + 2 pi n_k exactly.
    # Only unlimited angles (the root's): a limited joint moves inside its range, never "the short way"
    # through a limit (e.g. an arm elevation from 150° to -120° goes down through 0°, not over the top)
    ang = ang & ~(np.isfinite(lo) & np.isfinite(hi))
    u = q.copy()
    if len(q) > 1 and ang.any():
        path = q[:1, ang] + np.concatenate([np.zeros((1, ang.sum())),
                                            np.cumsum(wrap_angle(np.diff(q[:, ang], axis=0)), axis=0)])
        u[:, ang] = q[:, ang] + TWO_PI * np.round((path - q[:, ang]) / TWO_PI)

    t_key = (f - f[0]).astype(float)
    t = np.arange(f[-1] - f[0] + 1, dtype=float)
    if len(f) == 1:
        return q.copy()
    turn = model.heading(q[:1])[0] if model is not None else None
    if turn is not None:
        u[:, :3] = u[:, :3] @ turn  # the root's path in the first keyframe's heading frame (rows: x @ R = R^T x)
    # 2. monotone cubic per DOF (two keys: PCHIP's slopes are the chord, i.e. linear)
    out = PchipInterpolator(t_key, u, axis=0, extrapolate=False)(t)
    # 3. guards: stay within the bracketing keys (in unwrapped space), the limits, then wrap
    seg = np.clip(np.searchsorted(t_key, t, side="right") - 1, 0, len(f) - 2)
    a, b = u[seg], u[seg + 1]
    out = np.clip(out, np.minimum(a, b), np.maximum(a, b))
    if turn is not None:
        out[:, :3] = out[:, :3] @ turn.T
    out = np.clip(out, lo, hi)
    out[:, ang] = wrap_angle(out[:, ang])
    out[f - f[0]] = q
    return out


def _turned_between(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(N, 3) unit directions a share ``s`` (N, 1) of the way from direction ``a`` to ``b`` (3,): the heading
    about the vertical turned along the shorter way, the pitch blended. (A blend of the vectors themselves
    pointed a held foot whose heading turned 174° between its keyframes almost straight down: the ankle's
    limit stopped it at -67° and its toes went 65 mm through the floor, a helper's sweep of the dance's
    targets.)"""
    a, b = normalize(a), normalize(b)
    yaw_a = np.arctan2(a[0], a[2])
    yaw = yaw_a + s[:, 0] * wrap_angle(np.arctan2(b[0], b[2]) - yaw_a)
    pitch = (1 - s[:, 0]) * np.arcsin(np.clip(a[1], -1, 1)) + s[:, 0] * np.arcsin(np.clip(b[1], -1, 1))
    return np.column_stack([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)])


def hold_planted_feet(body: SimplifiedBody, keyframes: list[Keyframe], frames_q: np.ndarray) -> np.ndarray:
    """``frames_q`` (``interpolate_keyframes``' rows for ``keyframes``) with every foot that stands at
    one place at two consecutive keyframes held there in the frames between.

    Such a foot is planted at both (``hierarchy.planted_feet``) with targets within the foot contact
    tolerance of each other (``balance.default_tolerance``). Interpolating the DOF alone moves the
    body above it, so the foot slid and sank: on the development problem (115_10's own 7 keyframes,
    115_02 as reference) by up to 2.5 cm (3 % of a leg) and 2.0 cm below its keyframes. Its leg is
    solved in each frame between by the keyframes' two-bone IK (``SimplifiedBody.solve_limb``, one
    swivel: the interpolated knee's own plane, the joint limits kept) onto the blend of the foot's
    positions and directions at the two keyframes (their refined poses'; the direction's heading turns
    about the vertical, ``_turned_between``). Where the interpolated
    hip stands beyond the leg's reach the foot comes as close as the straight leg lets it. Keyframe
    rows and every other DOF are left as they are; a new array is returned.
    """
    m = body.model
    f0 = keyframes[0].frame
    out = np.array(frames_q, float)
    rows = [k.frame - f0 for k in keyframes]
    key_rot, key_pos = m.forward(out[rows], full=False)
    key_dir = m.link_directions(key_rot, key_pos)
    tolerance = balance.default_tolerance(m)
    held = {}  # part -> (frame rows, foot positions, foot directions)
    planted = [set(planted_feet(m, k)) for k in keyframes]
    for part, (foot, *_) in LIMBS.items():
        if foot not in ("left_foot", "right_foot"):
            continue
        span, where, towards = [], [], []
        for i in range(len(keyframes) - 1):
            a, b = keyframes[i].targets.get(foot), keyframes[i + 1].targets.get(foot)
            if (a is None or b is None or rows[i + 1] - rows[i] < 2 or foot not in planted[i] & planted[i + 1]
                    or np.linalg.norm(a.position - b.position) > tolerance):
                continue
            between = np.arange(rows[i] + 1, rows[i + 1])
            s = ((between - rows[i]) / (rows[i + 1] - rows[i]))[:, None]
            j = m.joint[foot]
            span.append(between)
            where.append((1 - s) * key_pos[i, j] + s * key_pos[i + 1, j])
            towards.append(_turned_between(key_dir[foot][i], key_dir[foot][i + 1], s))
        if span:
            held[part] = (np.concatenate(span), np.concatenate(where), np.concatenate(towards))
    if not held:
        return out
    frames = np.unique(np.concatenate([r for r, _, _ in held.values()]))
    world_rot, world_pos = m.forward(out[frames], full=False)  # legs do not move each other's roots
    for part, (r, goal, direction) in held.items():
        at = np.searchsorted(frames, r)
        index = body.part_index[part]
        values, _ = body.solve_limb(part, world_rot[at], world_pos[at], goal, direction, out[r][:, index], 1,
                                    np.zeros(len(r), bool))
        out[r[:, None], index] = values[:, 0]
    return out
