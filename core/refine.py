"""Continuous polish of a discrete keyframe pose (scipy.optimize.least_squares).

The discrete search meets targets exactly where the joint limits allow; where
they stopped a limb, or a target is out of reach, this stage moves the whole
body (within its limits) to bring the effectors onto their targets while
staying close to the chosen pose. It changes one keyframe pose at a time and
reports what is still missed; it never chooses among candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .model import BodyModel
from .targets import Keyframe

#: effector -> (upper, lower) roles of its limb
_LIMB = {"left_hand": ("left_upper_arm", "left_forearm"), "right_hand": ("right_upper_arm", "right_forearm"),
         "left_foot": ("left_thigh", "left_shin"), "right_foot": ("right_thigh", "right_shin")}
#: effector -> the role whose link gives its direction
DIRECTION_ROLE = {"left_hand": "left_hand", "right_hand": "right_hand",
                  "left_foot": "left_foot", "right_foot": "right_foot"}


@dataclass
class Refined:
    q: np.ndarray                 # (D,) polished pose
    errors: dict[str, float]      # effector -> distance to its target (file units)
    direction_errors: dict[str, float]  # effector -> angle to its target direction (radians)


def effector_errors(model: BodyModel, q: np.ndarray, keyframe: Keyframe, fk=None) -> tuple[dict, dict]:
    """Distances (file units) and direction angles (radians) of each targeted effector
    (``fk``: the pose's world rotations and positions, (1, J, ...), if computed)."""
    rot, pos = model.forward(q[None]) if fk is None else fk
    dirs = model.link_directions(rot, pos)
    dist, ang = {}, {}
    for name, target in keyframe.targets.items():
        dist[name] = float(np.linalg.norm(pos[0, model.joint[name]] - target.position))
        if target.direction is not None and DIRECTION_ROLE[name] in dirs:
            d = dirs[DIRECTION_ROLE[name]][0]
            ang[name] = float(np.arccos(np.clip(d @ target.direction / np.linalg.norm(d), -1, 1)))
    return dist, ang


def refine(model: BodyModel, q: np.ndarray, keyframe: Keyframe, *, tolerance: float, accept: float | None = None,
           margin=None, min_margin: float = 0.0, hold: dict | None = None, stay: float = 1e-3, fk=None,
           max_nfev: int = 10) -> Refined:
    """Polish ``q`` (D,) so targeted effectors land within ``tolerance`` (file units).

    Residuals: effector position errors over ``tolerance`` (scaled down to a
    gentle pull for a target out of reach: beyond its straight limb by 5 % of
    leg length from where ``q`` holds the limb's root; it gets the closest
    reach without dragging the others), direction errors
    (unit-vector differences, about the angle in radians, over 0.01), with ``margin`` (a function of (N, D) poses and
    their FK ``(rot, pos)`` giving the CoM's support margin, file units) the shortfall below
    ``min_margin`` over 1 % of leg length, for ``hold`` (effector -> unit
    direction, e.g. a flat supporting foot) the direction error over 0.02,
    and ``stay`` times the change of
    every DOF (angles in radians, translation in leg lengths). Bounds are
    the joint limits. Poses already within ``accept`` (default
    ``tolerance``; file units) of every target, with the CoM inside the
    support, are returned unchanged.
    """
    fk = model.forward(q[None]) if fk is None else fk
    dist, ang = effector_errors(model, q, keyframe, fk)
    balanced = margin is None or margin(q[None], fk)[0] >= 0.0
    accept = tolerance if accept is None else accept
    if balanced and all(d <= accept for d in dist.values()) and all(a <= 0.01 for a in ang.values()):
        return Refined(q.copy(), dist, ang)
    names = list(keyframe.targets)
    goal = np.array([keyframe.targets[n].position for n in names])
    joints = [model.joint[n] for n in names]
    # a target beyond its straight limb (by 5 % of leg length) from where ``q`` holds the limb's root is
    # out of reach: it pulls gently (closest reach) so it does not drag the targets that can be met
    _, pos0 = fk
    slack = np.ones((len(names), 1))
    for i, n in enumerate(names):
        upper, lower = _LIMB[n]
        straight = model.rest_length(upper, lower) + model.rest_length(lower, n)
        beyond = np.linalg.norm(goal[i] - pos0[0, model.joint[upper]]) - straight
        if beyond > 0.05 * model.leg_length:
            slack[i] = 0.1 * tolerance / beyond
    directions = {n: keyframe.targets[n].direction for n in names if keyframe.targets[n].direction is not None}
    weights = dict.fromkeys(directions, 0.01)
    for n, d in (hold or {}).items():
        if n not in directions:
            directions[n], weights[n] = d, 0.02
    scale = np.ones(model.dof)
    scale[:3] = model.leg_length

    def residuals(x: np.ndarray) -> np.ndarray:
        xs = np.atleast_2d(x)
        rot, pos = model.forward(xs)
        out = [((pos[:, joints] - goal) * slack / tolerance).reshape(len(xs), -1)]
        if directions:
            dirs = model.link_directions(rot, pos)
            for n, goal_dir in directions.items():
                d = dirs[DIRECTION_ROLE[n]]
                out.append((d / np.linalg.norm(d, axis=1, keepdims=True) - goal_dir) / weights[n])
        if margin is not None:
            short = np.maximum(min_margin - margin(xs, (rot, pos)), 0.0) / (0.01 * model.leg_length)
            out.append(short[:, None])
        out.append(stay * (xs - q) / scale)
        return np.concatenate(out, axis=1)

    def jacobian(x: np.ndarray) -> np.ndarray:
        h = 1e-6 * scale
        batch = np.vstack([x, x + np.diag(h)])  # one batched FK for all finite differences
        r = residuals(batch)
        return ((r[1:] - r[0]) / h[:, None]).T

    lo, hi = model.lower, model.upper
    x0 = np.clip(q, lo + 1e-9, hi - 1e-9)
    fit = least_squares(lambda x: residuals(x)[0], x0, jac=jacobian, bounds=(lo, hi), max_nfev=max_nfev,
                        x_scale=scale)
    dist, ang = effector_errors(model, fit.x, keyframe)
    return Refined(fit.x, dist, ang)
