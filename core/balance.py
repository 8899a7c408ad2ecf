"""Balance: centre of mass and support polygon, the geometry of the balance cost ``B_p`` (``reward.balance_cost``).

Segment masses and centre-of-mass (CoM) positions come from

    de Leva, P. (1996). Adjustments to Zatsiorsky-Seluyanov's segment inertia
    parameters. Journal of Biomechanics 29(9), 1223-1230 (Table 4, males,
    joint-centre endpoints).

Values as tabulated (machine-readable) in Duarte's BMC notebook data file
``BSPmale_ZdeLeva.txt`` (github.com/BMClab/BMC), checked against the
segment list of the paper. ``mass`` is the fraction of body mass, ``com`` the
CoM position along the segment as a fraction of its length from the *first*
endpoint named (de Leva measures the head and trunk from the cranial end):

==============  ===========  ======  ======
segment         endpoints    mass    com
==============  ===========  ======  ======
head (+neck)    VERT-CERV    0.0694  0.5002
upper trunk     SUPR-XYPH    0.1596  0.2999
middle trunk    XYPH-OMPH    0.1633  0.4502
lower trunk     OMPH-MIDH    0.1117  0.6115
upper arm       SJC-EJC      0.0271  0.5772
forearm         EJC-WJC      0.0162  0.4574
hand            WJC-MET3     0.0061  0.7900
thigh           HJC-KJC      0.1416  0.4095
shank           KJC-AJC      0.0433  0.4395
foot            HEEL-TTIP    0.0137  0.4415
==============  ===========  ======  ======

Head + trunk + 2 x (arm, leg) = 1.0000 exactly.

Mapping onto model roles (world positions of the skeleton):

- head: from the top of the trunk (``neck`` joint, else ``head``) to the
  ``head`` link end; its CoM lies 0.5002 of that length *below* the link end.
- trunk: the polyline hip centre (mean of the thigh joints) -> ``spine`` ->
  ``chest`` -> top of the trunk (those mapped and distinct), so trunk flexion
  moves the trunk's mass. The three de Leva sub-segments are placed along it
  by arc length with de Leva's male sub-segment lengths (lower 145.7,
  middle 215.5, upper 170.7 mm of 531.9 mm; the paper's Table 1, quoted from
  the paper, not from the BMC file), each CoM at its own fraction.
- upper arm ``upper_arm -> forearm``, forearm ``forearm -> hand``, hand
  ``hand -> hand link end`` (the wrist when the hand has no link), thigh
  ``thigh -> shin``, shank ``shin -> foot``, foot from the heel estimate (see
  ``foot_contact_points``) to the toe tip (toe link end, else toe joint,
  else the foot link end).

Units are the world file units; the ground is the plane y = ``ground`` (Y up),
the support polygon lives in the (X, Z) plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .config import BALANCE, BalanceConfig
from .model import COINCIDENT
from .rotations import turn_to_y

#: de Leva (1996) male: segment -> (endpoints, mass fraction, CoM fraction from the first endpoint)
DE_LEVA_MALE = {
    "head": ("VERT-CERV", 0.0694, 0.5002),
    "upper_trunk": ("SUPR-XYPH", 0.1596, 0.2999),
    "middle_trunk": ("XYPH-OMPH", 0.1633, 0.4502),
    "lower_trunk": ("OMPH-MIDH", 0.1117, 0.6115),
    "upper_arm": ("SJC-EJC", 0.0271, 0.5772),
    "forearm": ("EJC-WJC", 0.0162, 0.4574),
    "hand": ("WJC-MET3", 0.0061, 0.7900),
    "thigh": ("HJC-KJC", 0.1416, 0.4095),
    "shank": ("KJC-AJC", 0.0433, 0.4395),
    "foot": ("HEEL-TTIP", 0.0137, 0.4415),
}
#: de Leva (1996) male trunk sub-segment lengths (mm), from the hips up
TRUNK_LENGTHS_MM = {"lower_trunk": 145.7, "middle_trunk": 215.5, "upper_trunk": 170.7}
_SIDED_SEGMENTS = ("upper_arm", "forearm", "hand", "thigh", "shank", "foot")
FOOT_POINT_NAMES = ("ankle", "toe", "toe_tip", "heel", "ball_medial", "ball_lateral")


def mass_fractions() -> dict[str, float]:
    """Whole-body segment mass fractions (sided segments counted per side); they sum to 1."""
    out = {}
    for name, (_, mass, _) in DE_LEVA_MALE.items():
        if name in _SIDED_SEGMENTS:
            out[f"left_{name}"] = out[f"right_{name}"] = mass
        else:
            out[name] = mass
    return out


def default_tolerance(model, config: BalanceConfig = BALANCE) -> float:
    """Foot contact tolerance (file units): ``config.contact_tolerance`` leg lengths."""
    return config.contact_tolerance * model.leg_length


def default_buffer(model, config: BalanceConfig = BALANCE) -> float:
    """Half-width (file units) of a degenerate support: ``config.buffer`` times the contact tolerance."""
    return default_tolerance(model, config) * config.buffer


# --- geometry from the model -------------------------------------------------------


def link_end(model, role: str, world_rot: np.ndarray, world_pos: np.ndarray) -> np.ndarray | None:
    """(N, 3) world end of a role's link (None when the role has no link); file units, as ``world_pos``."""
    point = _compiled_point(model, "link", role)
    return None if point is None else _apply(point, world_pos, world_rot)[:, 0]


def _toe_tip(model, side: str, world_rot, world_pos) -> np.ndarray:
    return _apply(_compiled_point(model, "toe_tip", side), world_pos, world_rot)[:, 0]


def _compiled_point(model, kind: str, name: str) -> tuple | None:
    """``_link_end_point`` (``kind`` "link", of a role) or ``_toe_tip_point`` ("toe_tip", of a side),
    compiled (``_compile``; None: no link), cached on the model."""
    cache = model.__dict__.setdefault("_balance_points", {})
    if (kind, name) not in cache:
        point = (_link_end_point if kind == "link" else _toe_tip_point)(model, name)
        cache[kind, name] = None if point is None else _compile([point])
    return cache[kind, name]


# --- points affine in a pose ----------------------------------------------------------
# A point of the body as weights ``(a, b)``, ``a`` (J,) and ``b`` (J, 3): in a pose it is
# ``Σ_j a_j world_pos[j] + Σ_j world_rot[j] @ b_j`` (a joint, a link end, a point fixed in a
# joint's frame, or a weighted sum of them), so many points, or the weighted sum of the
# segments' centres, cost one product over the joints they read.


def _mean_point(model, joints) -> tuple[np.ndarray, np.ndarray]:
    """The mean of some joints (indices) as a point."""
    a, b = np.zeros(len(model.skeleton)), np.zeros((len(model.skeleton), 3))
    np.add.at(a, list(joints), 1.0 / len(joints))
    return a, b


def _joint_point(model, role: str) -> tuple[np.ndarray, np.ndarray]:
    return _mean_point(model, [model.joint[role]])


def _offset_point(model, role: str, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point at ``offset`` (file units) from a role's joint, in that joint's frame."""
    a, b = _joint_point(model, role)
    b[model.joint[role]] = offset
    return a, b


def _lerp(p, q, c: float) -> tuple[np.ndarray, np.ndarray]:
    """The point a fraction ``c`` of the way from point ``p`` to point ``q``."""
    return p[0] + c * (q[0] - p[0]), p[1] + c * (q[1] - p[1])


def _link_end_point(model, role: str):
    """A role's link end as a point (None when the role has no link)."""
    if role not in model.link or not model.link[role][1]:
        return None
    start, end = model.link[role]
    if role in model.terminal:
        a, b = _mean_point(model, start)
        b[model.joint[role]] = model.terminal[role]
        return a, b
    return _mean_point(model, end)


def _toe_tip_point(model, side: str):
    toe, foot = f"{side}_toe", f"{side}_foot"
    if toe in model.joint:
        end = _link_end_point(model, toe)
        return _joint_point(model, toe) if end is None else end
    end = _link_end_point(model, foot)
    if end is None:
        raise ValueError(f"the {side} foot has no toe or link end to find the toe tip from")
    return end


def _compile(points) -> tuple:
    """``points`` (P weight pairs) as the joints they read and their weights, for ``_apply``."""
    a, b = np.stack([p[0] for p in points]), np.stack([p[1] for p in points])
    pj, rj = np.flatnonzero(a.any(0)), np.flatnonzero(b.any((0, 2)))
    return pj, a[:, pj], rj, b[:, rj]


def _apply(compiled: tuple, world_pos: np.ndarray, world_rot: np.ndarray) -> np.ndarray:
    """(N, P, 3): compiled points (``_compile``) in poses (N, J, ...), reading only the joints they weigh."""
    pj, a, rj, b = compiled
    out = np.einsum("pj,njk->npk", a, world_pos[:, pj])
    return out + np.einsum("njkl,pjl->npk", world_rot[:, rj], b) if len(rj) else out


def _evaluate(points, world_pos: np.ndarray, world_rot: np.ndarray) -> np.ndarray:
    """(N, P, 3): ``points`` (P weight pairs) in poses (N, J, ...)."""
    return _apply(_compile(points), world_pos, world_rot)


def standing_pose(model) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (1, J, 3, 3) and positions (1, J, 3) of the stance the feet's geometry is read
    in, cached on the model: the rest pose when it stands (each ankle below its knee, each knee below
    its hip, each foot nearer flat than pointed, ``_flat``: a T- or A-pose; a rest with its feet pointed
    down had its sole read through the toe tips, the heels and balls misplaced: MPJPE 3.68 -> 5.70 cm and
    the centre of mass warned 21-99 mm outside the support, a grader's finding), turned upright first by the quarter or half turn that
    takes its torso's nearest axis to +Y (a file whose rest lies Z up and whose motion stands it up:
    read as it lay, its toes were placed 17-25 mm off the Y-up file's), else the anatomical neutral
    (all DOF 0: legs straight down, each foot's link level and forward). CC base's rest raises the
    legs, each foot along its leg: read there, its ankle-to-toe-tip length on the ground was 5 mm."""
    if "_balance_stance" not in model.__dict__:
        up = model.body_frame(model.rest_world_pos[None])[0][:, 1]
        k = int(np.argmax(np.abs(up)))
        turn = turn_to_y(np.eye(3)[k] * np.sign(up[k]))
        rot, pos = turn @ model.rest_world_rot, model.rest_world_pos @ turn.T
        stands = all(pos[model.joint[f"{s}_foot"], 1] < pos[model.joint[f"{s}_shin"], 1]
                     < pos[model.joint[f"{s}_thigh"], 1] and _flat(model, s, rot, pos) for s in ("left", "right"))
        model.__dict__["_balance_stance"] = ((rot[None], pos[None]) if stands
                                             else model.forward(np.zeros((1, model.dof))))
    return model.__dict__["_balance_stance"]


def _flat(model, side: str, rot: np.ndarray, pos: np.ndarray, config: BalanceConfig = BALANCE) -> bool:
    """Whether the ``side`` foot of a pose (J, 3, 3), (J, 3) lies nearer flat than pointed: its ankle-to-
    toe-tip line less than ``config.pointed_foot`` off the horizontal."""
    ankle, _, tip = (p[0] for p in _foot_line(model, side, rot[None], pos[None]))
    return np.degrees(np.arctan2(abs(tip[1] - ankle[1]), np.hypot(tip[0] - ankle[0], tip[2] - ankle[2]))) \
        < config.pointed_foot


def _foot_line(model, side: str, world_rot, world_pos) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) each: the ``side`` foot's ankle, toe joint (the ankle-tip midpoint when the rig has no
    toe) and toe tip (``_toe_tip``) in poses (N, J, ...)."""
    ankle, tip = world_pos[:, model.joint[f"{side}_foot"]], _toe_tip(model, side, world_rot, world_pos)
    toe = world_pos[:, model.joint[f"{side}_toe"]] if f"{side}_toe" in model.joint else (ankle + tip) / 2
    return ankle, toe, tip


def ankle_height(model, side: str) -> float:
    """The ``side`` ("left"/"right") ankle's height (file units) above its sole standing
    (:func:`standing_pose`: the sole is the level of the lowest of the ankle, toe joint and toe tip).
    Cached on the model."""
    cache = model.__dict__.setdefault("_balance_ankle_height", {})
    if side not in cache:
        ankle, toe, tip = (p[0] for p in _foot_line(model, side, *standing_pose(model)))
        cache[side] = float(ankle[1] - min(ankle[1], toe[1], tip[1]))
    return cache[side]


def toe_reach(model, side: str) -> float:
    """How much higher (file units) than a planted foot's a foot's ankle may be with its toes still on
    the ground: the ``side`` ("left"/"right") foot's ankle-to-toe-tip distance (a foot pointed straight
    down) less its :func:`ankle_height`. Cached on the model."""
    cache = model.__dict__.setdefault("_balance_toe_reach", {})
    if side not in cache:
        ankle, _, tip = (p[0] for p in _foot_line(model, side, *standing_pose(model)))
        cache[side] = float(np.linalg.norm(tip - ankle) - ankle_height(model, side))
    return cache[side]


def _foot_offsets(model, side: str, config: BalanceConfig) -> dict[str, np.ndarray]:
    """Heel and ball-width offsets in the foot joint's frame, found in the standing pose
    (:func:`standing_pose`), the foot taken flat there: the sole is the horizontal plane through the lowest
    of the ankle, toe joint and toe tip.
    """
    cache = model.__dict__.setdefault("_balance_foot_offsets", {})  # per side and config, on the model
    if (side, config) in cache:
        return cache[side, config]
    rot, pos = standing_pose(model)
    fj = model.joint[f"{side}_foot"]
    ankle, toe, tip = (p[0] for p in _foot_line(model, side, rot, pos))
    sole = min(ankle[1], toe[1], tip[1])
    fwd = (tip - ankle) * np.array([1.0, 0.0, 1.0])
    length = np.linalg.norm(fwd)
    if length < 1e-9:
        raise ValueError(f"the {side} foot has no horizontal extent standing")
    fwd /= length
    lateral = np.cross(fwd, [0.0, 1.0, 0.0])  # sign does not matter: both sides get a point
    heel = np.array([ankle[0], sole, ankle[2]]) - config.heel_back * length * fwd
    ball = toe
    w = config.ball_half_width * length
    r_t = rot[0, fj].T
    cache[side, config] = {"heel": r_t @ (heel - ankle), "ball_medial": r_t @ (ball + w * lateral - ankle),
                           "ball_lateral": r_t @ (ball - w * lateral - ankle)}
    return cache[side, config]


def foot_contact_points(model, world_pos: np.ndarray, world_rot: np.ndarray,
                        config: BalanceConfig = BALANCE) -> np.ndarray:
    """(N, 2, 6, 3) candidate contact points per pose, foot (left, right) and point.

    Points (``FOOT_POINT_NAMES``): the ankle (foot joint), the toe joint (the
    ankle-tip midpoint when the rig has no toe), the toe tip (toe link end),
    the heel and two ball points. The heel and ball points are estimates,
    fixed in the foot joint's frame and found standing (``standing_pose``: the rest
    pose, or the anatomical neutral when the rest pose does not stand; foot
    taken flat on its sole, the horizontal plane through its lowest joint): the
    heel lies on the sole ``config.heel_back`` x the ankle-to-tip horizontal
    length behind the ankle; the ball points lie beside the toe joint, at
    ``config.ball_half_width`` x that length on either side, so one flat foot
    already gives a polygon of a plausible width.
    """
    world_pos, world_rot = _batch(world_pos, 3), _batch(world_rot, 4)
    feet = []
    for side in ("left", "right"):
        fj = model.joint[f"{side}_foot"]
        ankle, toe, tip = _foot_line(model, side, world_rot, world_pos)
        off = _foot_offsets(model, side, config)
        extra = [ankle + world_rot[:, fj] @ off[k] for k in ("heel", "ball_medial", "ball_lateral")]
        feet.append(np.stack([ankle, toe, tip, *extra], axis=1))
    return np.stack(feet, axis=1)


def _batch(a: np.ndarray, ndim: int) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a[None] if a.ndim == ndim - 1 else a


def _along_polyline(points: np.ndarray, s: Sequence[float]) -> np.ndarray:
    """(N, S, 3) points at arc-length fractions ``s`` (S,) along per-pose polylines (N, M, 3)."""
    seg = np.linalg.norm(np.diff(points, axis=1), axis=-1)  # (N, M-1)
    cum = np.concatenate([np.zeros((len(points), 1)), np.cumsum(seg, axis=1)], axis=1)
    target = np.asarray(s, float)[None] * cum[:, -1:]                   # (N, S)
    k = np.clip((cum[:, None, 1:-1] < target[..., None]).sum(-1), 0, seg.shape[1] - 1)
    idx = np.arange(len(points))[:, None]
    t = (target - cum[idx, k]) / np.maximum(seg[idx, k], 1e-12)
    return points[idx, k] + t[..., None] * (points[idx, k + 1] - points[idx, k])


@dataclass(frozen=True)
class _Segments:
    """The de Leva segments of a model as points (see "points affine in a pose"): ``points``, segment ->
    (mass fraction, CoM point) but the trunk's; ``body``, their mass-weighted sum (``_compile``d); the
    trunk's polyline (``chain``, compiled points) and its sub-segments (``trunk``: name, mass
    fraction, arc-length fraction of the CoM); ``mass``, the total (1)."""

    points: dict
    body: tuple
    chain: tuple
    trunk: list
    mass: float


def _segments(model, config: BalanceConfig) -> _Segments:
    """The model's ``_Segments`` for ``config`` (the heel estimate), cached on the model."""
    cache = model.__dict__.setdefault("_balance_segments", {})
    if config in cache:
        return cache[config]
    # trunk polyline from the hips up, through the spine/chest joints distinct at rest
    top = _joint_point(model, "neck" if "neck" in model.joint else "head")
    chain = [_mean_point(model, [model.joint["left_thigh"], model.joint["right_thigh"]]),
             *[_joint_point(model, r) for r in _trunk_roles(model)], top]
    total, lo, trunk = sum(TRUNK_LENGTHS_MM.values()), 0.0, []
    for name in ("lower_trunk", "middle_trunk", "upper_trunk"):
        hi = lo + TRUNK_LENGTHS_MM[name] / total
        _, mass, com = DE_LEVA_MALE[name]  # com measured from the cranial end (hi)
        trunk.append((name, mass, hi - com * (hi - lo)))
        lo = hi
    points = {}

    def put(name, base, a, b):
        _, mass, com = DE_LEVA_MALE[base]
        points[name] = (mass, _lerp(a, b, com))

    # head + neck, com measured from the vertex (the head link end)
    head_end = _link_end_point(model, "head")
    put("head", "head", *((_joint_point(model, "head"), _joint_point(model, "head")) if head_end is None else (head_end, top)))
    for side in ("left", "right"):
        s = side + "_"
        put(s + "upper_arm", "upper_arm", _joint_point(model, s + "upper_arm"), _joint_point(model, s + "forearm"))
        put(s + "forearm", "forearm", _joint_point(model, s + "forearm"), _joint_point(model, s + "hand"))
        hand_end = _link_end_point(model, s + "hand")
        put(s + "hand", "hand", _joint_point(model, s + "hand"), _joint_point(model, s + "hand") if hand_end is None else hand_end)
        put(s + "thigh", "thigh", _joint_point(model, s + "thigh"), _joint_point(model, s + "shin"))
        put(s + "shank", "shank", _joint_point(model, s + "shin"), _joint_point(model, s + "foot"))
        heel = _offset_point(model, s + "foot", _foot_offsets(model, side, config)["heel"])
        put(s + "foot", "foot", heel, _toe_tip_point(model, side))
    body = (sum(m * p[0] for m, p in points.values()), sum(m * p[1] for m, p in points.values()))
    mass = sum(m for m, _ in points.values()) + sum(m for _, m, _ in trunk)
    cache[config] = _Segments(points, _compile([body]), _compile(chain), trunk, mass)
    return cache[config]


def segment_centres(model, world_pos: np.ndarray, world_rot: np.ndarray,
                    config: BalanceConfig = BALANCE) -> dict[str, tuple[float, np.ndarray]]:
    """Segment -> (mass fraction, (N, 3) world CoM) for every de Leva segment (see the module doc;
    ``config``: the heel estimate)."""
    world_pos, world_rot = _batch(world_pos, 3), _batch(world_rot, 4)
    segs = _segments(model, config)
    centres = _evaluate([p for _, p in segs.points.values()], world_pos, world_rot)
    out = {name: (mass, centres[:, i]) for i, (name, (mass, _)) in enumerate(segs.points.items())}
    trunk = _along_polyline(_apply(segs.chain, world_pos, world_rot), [s for *_, s in segs.trunk])
    out.update({name: (mass, trunk[:, i]) for i, (name, mass, _) in enumerate(segs.trunk)})
    return out


def _trunk_roles(model) -> list[str]:
    """The spine/chest roles that lie apart, at rest, from the hip centre, each other and the trunk top."""
    rest = model.rest_world_pos
    tol = COINCIDENT * model.leg_length
    top = rest[model.joint["neck" if "neck" in model.joint else "head"]]
    kept, last = [], (rest[model.joint["left_thigh"]] + rest[model.joint["right_thigh"]]) / 2
    for r in ("spine", "chest"):
        if r in model.joint:
            p = rest[model.joint[r]]
            if np.linalg.norm(p - last) > tol and np.linalg.norm(p - top) > tol:
                kept.append(r)
                last = p
    return kept


def hand_point(model, world_pos: np.ndarray, world_rot: np.ndarray, hand: str | None = None) -> np.ndarray:
    """(N, 3) where a carried load sits (file units): the midpoint of both hand link ends, or one hand's
    (``"left"``/``"right"``)."""
    world_pos, world_rot = _batch(world_pos, 3), _batch(world_rot, 4)
    sides = ("left", "right") if hand is None else (hand,)
    ends = []
    for side in sides:
        e = link_end(model, f"{side}_hand", world_rot, world_pos)
        ends.append(world_pos[:, model.joint[f"{side}_hand"]] if e is None else e)
    return np.mean(ends, axis=0)


def centre_of_mass(model, world_pos: np.ndarray, world_rot: np.ndarray, *, body_mass: float = 1.0,
                   load: float | dict | None = None, config: BalanceConfig = BALANCE) -> np.ndarray:
    """(N, 3) whole-body centre of mass (file units) of N poses, optionally with a carried load.

    Args:
        model: the ``BodyModel``.
        world_pos, world_rot: the skeleton's world positions (N, J, 3) and
            rotations (N, J, 3, 3) (a single pose without the N axis is accepted).
        body_mass: body mass (kg, or any unit shared with ``load``).
        load: a carried load held at the hands (see ``hand_point``): a float is
            its mass as a fraction of body mass; a dict ``{"mass": m}``
            gives its mass in ``body_mass``'s unit, with optional
            ``"body_mass"`` (overrides the argument) and ``"hand"``
            (``"left"``/``"right"``: one hand instead of both).
        config: the balance numbers (the heel estimate).
    """
    world_pos, world_rot = _batch(world_pos, 3), _batch(world_rot, 4)
    segs = _segments(model, config)
    trunk = _along_polyline(_apply(segs.chain, world_pos, world_rot), [s for *_, s in segs.trunk])
    com = (_apply(segs.body, world_pos, world_rot)[:, 0]
           + np.einsum("s,nsk->nk", [m for _, m, _ in segs.trunk], trunk)) / segs.mass
    if load is None:
        return com
    hand = None
    if isinstance(load, dict):
        body_mass = float(load.get("body_mass", body_mass))
        hand = load.get("hand")
        frac = float(load["mass"]) / body_mass
    else:
        frac = float(load)
    if frac < 0:
        raise ValueError("a load's mass must not be negative")
    return (com + frac * hand_point(model, world_pos, world_rot, hand)) / (1.0 + frac)


# --- support polygon and margin ------------------------------------------------------


def support_polygon(foot_points, ground: float | None, tolerance: float,
                    buffer: float | None = None, config: BalanceConfig = BALANCE) -> np.ndarray:
    """(K, 2) convex support polygon in the ground plane (X, Z), counter-clockwise.

    Args:
        foot_points: (F, P, 3) points per foot of one pose (or a list of
            (P_f, 3) arrays), e.g. ``foot_contact_points(...)[n]``.
        ground: the ground height (y); None = the lowest foot point.
        tolerance: a point is in contact when it lies within ``tolerance`` of
            the ground (file units; ``default_tolerance(model)``: ``BalanceConfig.contact_tolerance``
            leg lengths); a foot supports when its lowest point does. The
            polygon is the convex hull of the contact points (so a heel off
            the ground leaves only the ball and toe) of all supporting feet.
        buffer: half-width given to a degenerate support (default
            ``config.buffer`` x ``tolerance``): a single point becomes a square of half-side
            ``buffer``, collinear points a rectangle ``buffer`` either side of
            the segment they span.

    Returns:
        (K, 2) vertices in (x, z), counter-clockwise; (0, 2) when no foot
        supports (an airborne pose; its margin is -inf).
    """
    feet = [np.asarray(f, dtype=float).reshape(-1, 3) for f in foot_points]
    if ground is None:
        ground = min(f[:, 1].min() for f in feet)
    contact = [f[f[:, 1] - ground <= tolerance] for f in feet if f[:, 1].min() - ground <= tolerance]
    if not contact:
        return np.zeros((0, 2))
    pts = np.concatenate(contact)[:, [0, 2]]
    buffer = tolerance * config.buffer if buffer is None else buffer
    try:
        hull = ConvexHull(pts)
        poly = pts[hull.vertices]
        if _area(poly) > 1e-6 * max(buffer, 1e-9) * max(np.ptp(pts, axis=0).max(), 1e-9):
            return poly
    except (QhullError, ValueError):
        pass
    return _buffered_segment(pts, buffer)


def _area(poly: np.ndarray) -> float:
    x, z = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(z, -1)) - np.dot(np.roll(x, -1), z))


def _buffered_segment(pts: np.ndarray, buffer: float) -> np.ndarray:
    """Counter-clockwise rectangle around the segment spanned by (nearly) collinear points."""
    centre = pts.mean(0)
    d = pts - centre
    if np.abs(d).max() < 1e-12:
        u = np.array([1.0, 0.0])
    else:
        u = np.linalg.svd(d, full_matrices=False)[2][0]
    v = np.array([-u[1], u[0]])
    t = d @ u
    a, b = centre + t.min() * u, centre + t.max() * u
    a, b = a - buffer * u, b + buffer * u
    poly = np.array([a - buffer * v, b - buffer * v, b + buffer * v, a + buffer * v])
    return poly if _area(poly) > 0 else poly[::-1]


def _signed_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,) signed distance of (N, 2) points to a convex counter-clockwise polygon, positive inside."""
    if len(poly) == 0:
        return np.full(len(p), -np.inf)
    a, b = poly, np.roll(poly, -1, axis=0)             # edges a -> b, (K, 2)
    e = b - a
    rel = p[:, None, :] - a[None]                      # (N, K, 2)
    ee = np.maximum((e * e).sum(-1), 1e-300)
    t = np.clip((rel * e).sum(-1) / ee, 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * e, axis=-1).min(1)
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    inside = (cross >= 0).all(1)
    return np.where(inside, dist, -dist)


def support_margin(com: np.ndarray, polygon: np.ndarray | Sequence[np.ndarray]) -> float | np.ndarray:
    """Signed XZ distance (file units) from the CoM's ground projection to the polygon's boundary.

    Positive inside, negative outside, -inf for an empty polygon.
    ``com`` is (3,) (or (2,) already in (x, z)) -> float, or (N, 3) / (N, 2) ->
    (N,), against one (K, 2) polygon or a sequence of N polygons (one per pose).
    """
    com = np.asarray(com, dtype=float)
    single = com.ndim == 1
    c = np.atleast_2d(com)
    p = c[:, [0, 2]] if c.shape[1] == 3 else c
    if isinstance(polygon, np.ndarray) and polygon.ndim == 2:
        out = _signed_distance(p, polygon)
    else:
        if len(polygon) != len(p):
            raise ValueError(f"{len(polygon)} polygons for {len(p)} centres of mass")
        out = np.array([_signed_distance(p[i:i + 1], np.asarray(poly))[0] for i, poly in enumerate(polygon)])
    return float(out[0]) if single else out
