"""The character model: a canonical ~40-DOF humanoid over any skeleton.

The model drives the joints mapped to canonical roles (see ``mapping``);
every other joint (fingers, twist bones, face, clavicle helpers) keeps its
rest pose. Angles are anatomical, not the rig's: each role joint gets an
*anatomical frame* ``E = W @ A`` (``W`` its world rotation, ``A`` a constant
found from the rest pose) that equals the *body frame* when the character
stands in the canonical T-pose. The body frame is X = the character's left,
Y = up, Z = forward. A joint's angles describe ``Q = E_parent.T @ E_child``:
swing-twist about the child's long axis, read as rotation-vector components
about signed body axes (radians). Right-side axes are the left ones mirrored
(``(x, y, z) -> (x, -y, -z)`` for rotation axes), so the same limits hold on
both sides.

The anatomical neutral (all angles 0) is defined geometrically from the
canonical T-pose, not from the file's zero pose: a role's angle is 0 when its
link points in the table's canonical direction relative to its parent's
anatomical frame, twisted by its canonical secondary (hip line for the
pelvis, hips + shoulders for the spine, shoulder line for the chest, the
limb-plane normal for arms and legs, the parent's X for neck and head). The
pelvis is neutral when it is the rest pose's body frame (hip line, hip centre
to neck base). So the torso reads as the bends its rest joints really have
(CMU 31-joint: spine 10.7° forward, its lower back-to-neck link leaning from
the hip-centre line; CC base: all within 5°), and a rig whose zero pose is no
stance reads as what it is (CC base: legs raised 176°, arms up); limits are
measured from the neutral, so they mean the same on every rig. A head whose
rest descendants lie more than 30° off its neck (CC base's face bones at zero
rotation point sideways) takes the neck's direction as its link. The rest
pose is always exactly a pose of the model.

Joint table (left side; axis = the body axis whose component is the DOF,
limits in degrees; right side mirrored). Root: 3 translations (file units,
world position of the pelvis joint) + 3 rotations. 43 joint angles, 49 DOF:

=============  =====  =========  ===========================================
role           kind   long axis  DOF: axis [lower, upper]
=============  =====  =========  ===========================================
pelvis         root   +Y         tilt_x +X, yaw +Y, tilt_z +Z (unlimited)
spine          ball   +Y         flex +X [-40, 90], bend +Z [-45, 45], twist +Y [-60, 60]
chest          ball   +Y         flex +X [-40, 80], bend +Z [-45, 45], twist +Y [-60, 60]
neck           swing  +Y         flex +X [-70, 80], bend +Z [-50, 50]
head           ball   +Y         flex +X [-60, 60], bend +Z [-45, 45], twist +Y [-80, 80]
shoulder       swing  +X         protract -Y [-40, 40], elevate +Z [-30, 50]
upper_arm      ball   +X         elevate +Z [-130, 160], flex -Y [-100, 160], twist +X [-110, 110]
forearm        hinge  +X         flex -Y [-10, 160]
hand           swing  +X         flex -Z [-90, 90], deviate -Y [-50, 50]
thigh          ball   -Y         flex -X [-45, 145], abduct +Z [-45, 85], twist +Y [-75, 75]
shin           hinge  -Y         flex +X [-10, 165]
foot           swing  +Z         dorsiflex -X [-70, 55], toe_out +Y [-50, 50]
toe            swing  +Z         extend -X [-60, 90], spread +Y [-35, 35]
=============  =====  =========  ===========================================

"ball" = 3 DOF, "swing" = 2 DOF (twist about the joint's own link dropped,
so the link direction is kept exactly; its two axes are the table's, turned
onto the link), "hinge" = 1 DOF (elbows and knees; the
arm's and leg's anatomical frames share the hinge axis so the hinge is
exact). Optional roles (spine, chest, neck, shoulders, toes) that a rig
lacks simply drop their DOF.

A rig may declare its own elbow or knee hinge (:class:`Hinge`: a rig that
locks the bone's other rotation axes, as a Limit Rotation or an IK's axis
locks do): the hinge then turns about that axis, fixed in the parent's
anatomical frame, so the bone's own rotation is about its declared axis
only (the limb-plane normal of a near-straight rest limb is a guess, and the
metarig's elbow axis lies 12.5° from it), and the rig's range of that
rotation narrows the hinge's limits.

A rig may also limit any role joint's own rotation (:class:`RigLimit`: a Limit
Rotation in the bone's local space, as Euler angles within ranges): the model's
table does not hold it, so the solvers that must meet targets on the rig keep
every pose's :meth:`BodyModel.limit_slack` from going negative (``refine``);
the rig would otherwise turn the joint back into its range after the pose is
set, moving the hand or foot below it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from .mapping import OPTIONAL_ROLES
from .rotations import (
    about_vertical,
    euler_angles,
    frame,
    from_euler,
    from_rotvec,
    least_turn,
    normalize,
    swing_twist,
)
from .skeleton import Skeleton, forward_kinematics

X, Y, Z = np.eye(3)

# role: (canonical parent, link direction, frame secondary, kind, ((dof, axis, lo°, hi°), ...))
_LEFT_SPECS = {
    "pelvis": (None, Y, X, "root", (("tilt_x", X, -180, 180), ("yaw", Y, -180, 180),
                                    ("tilt_z", Z, -180, 180))),
    "spine": ("pelvis", Y, X, "ball", (("flex", X, -40, 90), ("bend", Z, -45, 45), ("twist", Y, -60, 60))),
    "chest": ("spine", Y, X, "ball", (("flex", X, -40, 80), ("bend", Z, -45, 45), ("twist", Y, -60, 60))),
    "neck": ("chest", Y, X, "swing", (("flex", X, -70, 80), ("bend", Z, -50, 50))),
    "head": ("neck", Y, X, "ball", (("flex", X, -60, 60), ("bend", Z, -45, 45), ("twist", Y, -80, 80))),
    "shoulder": ("chest", X, Z, "swing", (("protract", -Y, -40, 40), ("elevate", Z, -30, 50))),
    "upper_arm": ("shoulder", X, -Y, "ball", (("elevate", Z, -130, 160), ("flex", -Y, -100, 160),
                                              ("twist", X, -110, 110))),
    "forearm": ("upper_arm", X, -Y, "hinge", (("flex", -Y, -10, 160),)),
    "hand": ("forearm", X, -Y, "swing", (("flex", -Z, -90, 90), ("deviate", -Y, -50, 50))),
    "thigh": ("pelvis", -Y, X, "ball", (("flex", -X, -45, 145), ("abduct", Z, -45, 85), ("twist", Y, -75, 75))),
    "shin": ("thigh", -Y, X, "hinge", (("flex", X, -10, 165),)),
    "foot": ("shin", Z, -X, "swing", (("dorsiflex", -X, -70, 55), ("toe_out", Y, -50, 50))),
    "toe": ("foot", Z, -X, "swing", (("extend", -X, -60, 90), ("spread", Y, -35, 35))),
}
_SIDED = ("shoulder", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")
#: canonical roles in model order (a parent before its children)
ROLE_ORDER = ("pelvis", "spine", "chest", "neck", "head",
              *[f"{side}_{p}" for side in ("left", "right") for p in _SIDED[:4]],
              *[f"{side}_{p}" for side in ("left", "right") for p in _SIDED[4:]])
#: the five parts of the simplified model: roles and the variable-length axis (from joint, to joint)
PARTS = {
    "left_arm": (("left_shoulder", "left_upper_arm", "left_forearm", "left_hand"), ("left_upper_arm", "left_hand")),
    "right_arm": (("right_shoulder", "right_upper_arm", "right_forearm", "right_hand"),
                  ("right_upper_arm", "right_hand")),
    "torso": (("spine", "chest", "neck", "head"), ("pelvis", "neck")),
    "left_leg": (("left_thigh", "left_shin", "left_foot", "left_toe"), ("left_thigh", "left_foot")),
    "right_leg": (("right_thigh", "right_shin", "right_foot", "right_toe"), ("right_thigh", "right_foot")),
}
#: roles that may end each role's link, first mapped one wins (terminal roles end at their descendants)
_CHAIN = {"pelvis": ("spine", "chest", "neck", "head"), "spine": ("chest", "neck", "head"),
          "chest": ("neck", "head"), "neck": ("head",), "shoulder": ("upper_arm",), "upper_arm": ("forearm",),
          "forearm": ("hand",), "thigh": ("shin",), "shin": ("foot",), "foot": ("toe",)}
#: each limb once: its (upper, lower, end) roles, prefixed ``left_``/``right_`` (the other tables derive)
LIMB_SEGMENTS = {"arm": ("upper_arm", "forearm", "hand"), "leg": ("thigh", "shin", "foot")}
SIDES = ("left", "right")
#: limb segment pairs that share a hinge axis (upper, lower)
HINGE_PAIRS = {upper: lower for upper, lower, _ in LIMB_SEGMENTS.values()}
TORSO = ("pelvis", "spine", "chest", "neck", "head")
#: the limb roles whose segments the two-bone IK needs a rest direction for
_LIMB_ROLES = tuple(f"{side}_{kind}" for side in SIDES for kinds in LIMB_SEGMENTS.values() for kind in kinds)
#: degrees: a head's rest descendants further off its neck's direction do not give the head's link
_HEAD_OFF_NECK = 30.0
#: leg lengths: rest joints closer than this are one point (a rig's zero-length links, coincident joints)
COINCIDENT = 1e-3
_MIRROR_POLAR = np.array([-1.0, 1.0, 1.0])
_MIRROR_AXIAL = np.array([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Hinge:
    """A rig's own elbow or knee hinge: the lower limb role's joint turns about ``axis`` only (a
    direction in the skeleton's world at rest), ``lower`` to ``upper`` radians from its rest pose
    (right-hand rule about ``axis``; infinite: no range of the rig's own)."""

    axis: tuple[float, float, float]
    lower: float = -np.inf
    upper: float = np.inf


@dataclass(frozen=True)
class RigLimit:
    """A rig's own limit on a role joint's rotation (a Blender Limit Rotation in local space): the
    joint's pose rotation (``BodyModel.to_pose``: relative to its rest, in its own frame) read as Euler
    angles in ``order`` (``"XYZ"``: about X first, then Y, then Z, about fixed axes, as Blender's), each
    within ``lower``..``upper`` radians (infinite: that axis is free). With ``wrap`` an angle counts
    within 180° of its range's middle, as Blender's Limit Rotation wraps it; without (its *Legacy
    Behavior*), as read, within ±180°. With ``offset`` (a rotation, 3x3 rows) the limit is another
    bone's, whose pose rotation is ``offset @ local`` (a control the joint's bone follows). ``also``:
    more such limits on the joint, applied after this one (of other orders or bones)."""

    order: str
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    wrap: bool = True
    offset: tuple[tuple[float, float, float], ...] | None = None
    also: tuple[RigLimit, ...] = ()

    def angles(self, local: np.ndarray) -> np.ndarray:
        """(N, 3) the Euler angles (radians) of pose rotations ``local`` (N, 3, 3) the limit compares
        with its ranges."""
        angles = euler_angles(local if self.offset is None else np.asarray(self.offset) @ local, self.order)
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        both = np.isfinite(lo) & np.isfinite(hi)
        if not self.wrap or not both.any():
            return angles
        mid = np.zeros(3)
        mid[both] = 0.5 * (lo[both] + hi[both])
        return np.where(both, mid + np.mod(angles - mid + np.pi, 2 * np.pi) - np.pi, angles)

    def slack(self, local: np.ndarray) -> np.ndarray:
        """(N, K) radians by which pose rotations ``local`` (N, 3, 3) lie inside each bound (negative:
        beyond it): per limited axis, ``upper - angle`` and ``angle - lower``; then ``also``'s."""
        out = [np.zeros((len(local), 0))]
        for box in (self, *self.also):
            angles = box.angles(local)
            lo, hi = np.asarray(box.lower, float), np.asarray(box.upper, float)
            out += [v[:, None] for k in np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
                    for v in (hi[k] - angles[:, k], angles[:, k] - lo[k])]
        return np.concatenate(out, axis=1)

    def clamp(self, local: np.ndarray) -> np.ndarray:
        """(N, 3, 3) pose rotations ``local`` (N, 3, 3) turned into the ranges as the rig turns them
        (the Euler angles clipped), then into ``also``'s."""
        for box in (self, *self.also):
            turned = from_euler(np.clip(box.angles(local), box.lower, box.upper), box.order)
            local = turned if box.offset is None else np.asarray(box.offset).T @ turned
        return local


@dataclass(frozen=True)
class RoleSpec:
    """Canonical definition of one role on one side (vectors in the body frame)."""

    role: str
    parent: str | None
    direction: np.ndarray      # link direction in the canonical pose
    secondary: np.ndarray      # frame's second axis (the hinge axis on arms and legs)
    kind: str                  # root | ball | swing | hinge
    dof_names: tuple[str, ...]
    dof_axes: np.ndarray       # (k, 3) signed body axes
    lower: np.ndarray          # (k,) radians
    upper: np.ndarray          # (k,) radians


def role_spec(role: str) -> RoleSpec:
    """The canonical spec of ``role`` (right side mirrored from the left)."""
    side, _, base = role.partition("_") if role.split("_")[0] in ("left", "right") else ("", "", role)
    parent, d, s, kind, dofs = _LEFT_SPECS[base]
    if side == "right":
        d, s = d * _MIRROR_POLAR, s * _MIRROR_AXIAL
        axes = np.array([a * _MIRROR_AXIAL for _, a, _, _ in dofs])
    else:
        axes = np.array([a for _, a, _, _ in dofs])
    if parent in _SIDED:
        parent = f"{side}_{parent}"
    return RoleSpec(role, parent, d, s, kind, tuple(f"{role}.{n}" for n, *_ in dofs), axes,
                    np.radians([lo for *_, lo, _ in dofs]), np.radians([hi for *_, hi in dofs]))


class BodyModel:
    """The canonical humanoid bound to one skeleton and role mapping.

    Args:
        skeleton: the character's skeleton (rest pose used; Y up).
        mapping: role -> joint name (None for absent optional roles).
        translation_joint: joint whose pose translation carries the root
            motion (default: the pelvis joint).
        hinges: a forearm or shin role -> the rig's own :class:`Hinge` there.
        limits: a role -> the rig's own :class:`RigLimit` on its joint's rotation.

    Attributes:
        roles: the mapped roles in model order.
        leg_length: mean rest hip-knee-ankle length (file units), the model's scale.
        dof_names, lower, upper: the DOF vector layout and limits
            (``root.tx/ty/tz`` in file units, angles in radians).
    """

    def __init__(self, skeleton: Skeleton, mapping: dict[str, str | None],
                 translation_joint: str | None = None, hinges: dict[str, Hinge] | None = None,
                 limits: dict[str, RigLimit] | None = None):
        self.skeleton = skeleton
        self.joint = {r: skeleton.index(n) for r, n in mapping.items() if n}
        missing = [r for r in ROLE_ORDER if r not in self.joint and r not in OPTIONAL_ROLES]
        if missing:
            raise ValueError(f"the model needs these roles mapped: {', '.join(missing)}")
        self.hinges = dict(hinges or {})
        wrong = [r for r in self.hinges if r not in self.joint or role_spec(r).kind != "hinge"]
        if wrong:
            raise ValueError(f"hinges given for {', '.join(wrong)}: only mapped forearms and shins are hinges")
        unmapped = [r for r in (limits or {}) if r not in self.joint]
        if unmapped:
            raise ValueError(f"rotation limits given for unmapped roles: {', '.join(unmapped)}")
        self.limits = {r: limits[r] for r in ROLE_ORDER if r in (limits or {})}
        self.roles = tuple(r for r in ROLE_ORDER if r in self.joint)
        self.spec = {r: role_spec(r) for r in self.roles}
        # the DOF about the role's own link (twist), per role
        self._long = {r: np.abs(sp.dof_axes @ sp.direction) > 0.5 for r, sp in self.spec.items()}
        self.parent = {r: self._mapped_ancestor(r) for r in self.roles}
        names = ["root.tx", "root.ty", "root.tz"]
        lower, upper, self.slices = [-np.inf] * 3, [np.inf] * 3, {}
        for r in self.roles:
            sp = self.spec[r]
            self.slices[r] = slice(len(names), len(names) + len(sp.dof_names))
            names += sp.dof_names
            lower += list(sp.lower if sp.kind != "root" else [-np.inf] * 3)
            upper += list(sp.upper if sp.kind != "root" else [np.inf] * 3)
        self.dof_names = tuple(names)
        self.lower, self.upper = np.array(lower), np.array(upper)
        self.rest_world_rot, self.rest_world_pos = skeleton.rest_pose()
        self._check_lengths()
        self._find_links()
        self._anatomical_alignment()
        # the limbs' IK needs every limb segment's rest direction (a zero-length link has none)
        flat = [r for r in self.roles if r in _LIMB_ROLES and r not in self.axes]
        if flat:
            leaves = [r for r in flat if not skeleton.children(self.joint[r])]
            why = ("no child joint or End Site to point to (add an End Site at the knuckles or toes)" if leaves
                   else "the joints below sit on it (a zero OFFSET or bone?)")
            raise ValueError(f"{', '.join(f'{r} {skeleton.names[self.joint[r]]!r}' for r in (leaves or flat))}: "
                             f"no link in the rest pose: {why}; the model needs a direction for every limb segment")
        self._pose_constants(translation_joint)

    @property
    def dof(self) -> int:
        return len(self.dof_names)

    # --- construction -------------------------------------------------------------

    def _check_lengths(self) -> None:
        """Limb segments and the hip line must have length at rest (else the mapping is wrong)."""
        names = self.skeleton.names
        pairs = [("left_thigh", "right_thigh")] + [(f"{s}_{a}", f"{s}_{b}") for s in SIDES
                                                   for kinds in LIMB_SEGMENTS.values() for a, b in pairwise(kinds)]
        size = max(np.ptp(self.rest_world_pos, axis=0).max(), 1e-12)
        for a, b in pairs:
            if self.rest_length(a, b) < 1e-4 * size:
                raise ValueError(f"roles {a} ({names[self.joint[a]]}) and {b} ({names[self.joint[b]]}) sit at the "
                                 "same place in the rest pose; map them to joints that are apart")

    def _mapped_ancestor(self, role: str) -> str | None:
        parent = self.spec[role].parent
        while parent is not None and parent not in self.joint:
            parent = role_spec(parent).parent
        if parent is not None and not self.skeleton.is_ancestor(self.joint[parent], self.joint[role]):
            raise ValueError(f"role {role} ({self.skeleton.names[self.joint[role]]}) is not below "
                             f"{parent} ({self.skeleton.names[self.joint[parent]]})")
        return parent

    def _find_links(self) -> None:
        """Each role's link as (start joints, end joints): directions are means of their positions."""
        pos = self.rest_world_pos
        hips = [self.joint["left_thigh"], self.joint["right_thigh"]]
        self.leg_length = float(np.mean([self.rest_length(f"{s}_thigh", f"{s}_shin")
                                         + self.rest_length(f"{s}_shin", f"{s}_foot") for s in ("left", "right")]))
        tol = COINCIDENT * self.leg_length
        self.link, self.terminal, self.link_start, self.link_end = {}, {}, {}, {}
        for r in self.roles:
            start = hips if r == "pelvis" else [self.joint[r]]
            base = r.split("_", 1)[1] if r.startswith(("left_", "right_")) else r
            side = r[: len(r) - len(base)]
            # the first mapped role along the chain is r's model child, so the link is rigid in r's frame
            nxt = next((side + c for c in _CHAIN.get(base, ()) if side + c in self.joint), None)
            end = [self.joint[nxt]] if nxt else self._descendant_end(self.joint[r], tol)
            vec = pos[end].mean(0) - pos[start].mean(0) if end else np.zeros(3)
            self.link[r] = (start, end if np.linalg.norm(vec) > tol else [])
            if r == "head" and self.link[r][1] and "neck" in self.link and self.link["neck"][1]:
                # a face whose rest lies turned off the neck (CC base's face bones at zero rotation point
                # sideways; its clips turn them into place) says nothing of the head: continue the neck
                neck = pos[self.link["neck"][1]].mean(0) - pos[self.link["neck"][0]].mean(0)
                if np.degrees(np.arccos(np.clip(normalize(vec) @ normalize(neck), -1, 1))) > _HEAD_OFF_NECK:
                    vec = normalize(neck) * np.linalg.norm(vec)
            if not nxt and self.link[r][1]:
                self.terminal[r] = self.rest_world_rot[self.joint[r]].T @ vec
            if r in TORSO and nxt and self.link[r][1]:
                # a torso link reaches the last torso role sitting on its end joint (CMU's chest joint is its neck's)
                chain = [c for c in _CHAIN[r] if c in self.joint]
                self.link_end[r] = nxt
                for c in chain[chain.index(nxt) + 1:]:
                    if np.linalg.norm(pos[self.joint[c]] - pos[self.joint[nxt]]) > tol:
                        break
                    self.link_end[r] = c
                # and starts at the first torso role on its start joint (CMU's spine joint is its pelvis's)
                self.link_start[r] = r
                for c in reversed([c for c in TORSO[:TORSO.index(r)] if c in self.joint and r != "pelvis"]):
                    if np.linalg.norm(pos[self.joint[c]] - pos[self.joint[r]]) > tol:
                        break
                    self.link_start[r] = c

    def _descendant_end(self, j: int, tol: float) -> list[int]:
        """End of a terminal link: the own end site, else the first generation of descendants off the joint."""
        sk, pos = self.skeleton, self.rest_world_pos
        kids = sk.children(j)
        ends = [c for c in kids if sk.end_site[c]]
        if ends and np.linalg.norm(pos[ends[0]] - pos[j]) > tol:
            return ends[:1]
        generation = kids
        while generation:
            if np.linalg.norm(pos[generation].mean(0) - pos[j]) > tol:
                return generation
            generation = [g for c in generation for g in sk.children(c)]
        return []

    def rest_length(self, a: str, b: str) -> float:
        """Rest distance between two roles' joints (file units)."""
        return float(np.linalg.norm(self.rest_world_pos[self.joint[a]] - self.rest_world_pos[self.joint[b]]))

    def link_directions(self, world_rot: np.ndarray, world_pos: np.ndarray) -> dict[str, np.ndarray]:
        """Unnormalised link vectors (N, 3) per role with a non-degenerate link.

        A link between two roles is measured between their joints; a terminal
        link (head, hands, toes) is the rest vector carried rigidly by the
        role's own joint, so unmapped joints below it (fingers, face) that a
        clip may rotate do not bend it.
        """
        out = {}
        for r, (s, e) in self.link.items():
            if e and r in self.terminal:
                out[r] = world_rot[:, self.joint[r]] @ self.terminal[r]
            elif e:
                end = world_pos[:, e[0]] if len(e) == 1 else world_pos[:, e].mean(1)
                out[r] = end - (world_pos[:, s[0]] if len(s) == 1 else world_pos[:, s].mean(1))
        return out

    def body_frame(self, world_pos: np.ndarray) -> np.ndarray:
        """(N, 3, 3) body frames [left, up, forward] from hips and upper torso."""
        lt, rt = world_pos[:, self.joint["left_thigh"]], world_pos[:, self.joint["right_thigh"]]
        top = next(r for r in ("neck", "chest", "head") if r in self.joint)
        up = world_pos[:, self.joint[top]] - (lt + rt) / 2
        return frame(up, lt - rt)[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])

    def secondaries(self, world_rot: np.ndarray, world_pos: np.ndarray, frames: dict[str, np.ndarray],
                    hinge_fallback: dict[str, np.ndarray], **bend_thresholds) -> dict[str, np.ndarray]:
        """Frame secondary axes per role for a batch of poses.

        Positional where possible, so a rig's own bone rolls do not matter:
        the pelvis uses the hip-to-hip line, the chest the shoulder line
        (upper-arm joints), the spine their mean; arms and legs the limb
        plane's normal (``hinge_axis``, signed and stabilised by
        ``hinge_fallback``), which hands, feet and toes share. The neck, head
        and clavicles use the given frames' secondary (``frames[r] @ spec.secondary``).
        """
        dirs = self.link_directions(world_rot, world_pos)
        jp = {r: world_pos[:, j] for r, j in self.joint.items()}
        out = {r: frames[r] @ self.spec[r].secondary for r in self.roles if r in frames}
        hips = normalize(jp["left_thigh"] - jp["right_thigh"])
        shoulders = normalize(jp["left_upper_arm"] - jp["right_upper_arm"])
        out.update(pelvis=hips, spine=hips + shoulders, chest=shoulders)
        for side in ("left", "right"):
            for upper, lower in HINGE_PAIRS.items():
                u, lo = f"{side}_{upper}", f"{side}_{lower}"
                if u in dirs and lo in dirs:
                    out[u] = out[lo] = hinge_axis(dirs[u], dirs[lo], hinge_fallback[u], **bend_thresholds)
                else:
                    out[u] = out[lo] = hinge_fallback[u]
            # feet and toes turn about the knee's axis, reversed (the table's foot/toe secondary is -X)
            out[f"{side}_foot"] = out[f"{side}_toe"] = -out[f"{side}_shin"]
            out[f"{side}_hand"] = out[f"{side}_forearm"]
        # the torso's are positional: a rig that maps no spine has one too (a retarget target's spine needs it)
        return {r: v for r, v in out.items() if r in self.joint or r in ("spine", "chest")}

    def torso_axis(self, world_pos: np.ndarray) -> np.ndarray:
        """(N, 3) torso axis of the simplified model: pelvis joint to neck base (chest, else head, if no
        neck; a role whose joint stands on the pelvis's at rest is passed over: a minimal rig's one spine
        joint on its hips gave a zero axis)."""
        pelvis = self.rest_world_pos[self.joint["pelvis"]]
        tops = [r for r in ("neck", "chest", "head") if r in self.joint]
        top = next((r for r in tops if np.linalg.norm(self.rest_world_pos[self.joint[r]] - pelvis)
                    > COINCIDENT * self.leg_length), tops[0])
        return world_pos[:, self.joint[top]] - world_pos[:, self.joint["pelvis"]]

    def _anatomical_alignment(self) -> None:
        """A[r] = W_rest.T @ E_rest: the anatomical neutral, placed on the rest pose geometrically.

        The neutral is the canonical T-pose, not the file's zero pose: angle 0
        of a role means its link points in the canonical direction of the
        table relative to its parent's anatomical frame, with the canonical
        secondary axis (hip line, shoulder line, limb-plane normal, else the
        parent's X). The pelvis, the root, is upright when it is the body
        frame of the rest pose (X along the hip line, Y from the hip centre
        to the neck base). Each torso link is measured from the frame below
        it, so a chain whose rest joints lie on a curve reads as the bends it
        really has (CMU: lower back to neck 10.7° forward of the hip-centre-
        to-neck line, neck 1.6°, head -3°; CC base: every torso angle within
        5°), and a zero pose that is not a stance reads as the posture it is
        (CC base: thighs flexed 176°, arms raised). A torso role without a
        link of its own (CMU's chest joint sits on its neck) continues its
        parent's frame. Limits are measured from this neutral. ``axes[r]``
        is the link direction and frame secondary in r's anatomical frame,
        the same for every pose.
        """
        pos, rot = self.rest_world_pos[None], self.rest_world_rot
        body = self.body_frame(pos)
        canon = {r: body @ self.spec[r].secondary for r in self.roles}
        rot_n = rot[None]
        sec = self.secondaries(rot_n, pos, {r: body for r in self.roles},
                               {r: canon[r] for r in self.roles if r.split("_", 1)[-1] in ("upper_arm", "thigh")},
                               straight=np.radians(0.5), bent=np.radians(1.0))
        dirs = self.link_directions(rot_n, pos)
        self.A, self.axes, self.dof_axes, self.twist_axis, e_rest = {}, {}, {}, {}, {}
        for r in self.roles:
            sp, parent = self.spec[r], self.parent[r]
            if parent is None:
                e_rest[r] = body[0]
            elif r in dirs:
                # neck and head twist with the frame below them (no positional secondary of their own)
                secondary = e_rest[parent][None] @ sp.secondary if r in ("neck", "head") else sec[r]
                e_rest[r] = frame(dirs[r], secondary)[0] @ frame(sp.direction, sp.secondary).T
            else:
                e_rest[r] = e_rest[parent] if r in TORSO else body[0]
            # a swing joint's axes follow its own link, so dropping the twist keeps the link's direction
            link = normalize(e_rest[r].T @ dirs[r][0]) if r in dirs else sp.direction
            align = _minimal_rotation(sp.direction, link) if sp.kind == "swing" else np.eye(3)
            self.dof_axes[r] = sp.dof_axes @ align.T
            self.twist_axis[r] = align @ np.abs(sp.direction)
            if r in self.hinges:  # the rig's own axis, fixed in the parent's frame, signed as the table's
                axis = normalize(e_rest[parent].T @ np.asarray(self.hinges[r].axis, float))
                if abs(axis @ sp.dof_axes[0]) < 0.5:
                    raise ValueError(f"{r} ({self.skeleton.names[self.joint[r]]}): the rig's hinge axis is more "
                                     "than 60° from the limb's bending axis")
                sign = float(np.sign(axis @ sp.dof_axes[0]))
                self.dof_axes[r] = sign * axis[None]
            if sp.kind in ("swing", "hinge"):  # the rest pose itself must be a pose of the model
                pe = e_rest[parent]
                rest_values = self.decompose(r, pe.T @ e_rest[r][None], clamp=False)
                e_rest[r] = pe @ self.compose(r, rest_values)[0]
                if r in self.hinges:
                    self._narrow_hinge(r, float(rest_values[0, 0]), sign)
            self.A[r] = rot[self.joint[r]].T @ e_rest[r]
            if r in dirs:
                self.axes[r] = (normalize(e_rest[r].T @ dirs[r][0]), normalize(e_rest[r].T @ sec[r][0]))

    def _narrow_hinge(self, role: str, rest: float, sign: float) -> None:
        """Intersect a declared hinge's range with the joint's limits: the hinge angle is ``rest`` (radians)
        at rest and grows by ``sign`` times the rig's angle about its axis."""
        h, sl = self.hinges[role], self.slices[role]
        lo, hi = sorted((rest + sign * h.lower, rest + sign * h.upper))
        self.lower[sl], self.upper[sl] = np.maximum(self.lower[sl], lo), np.minimum(self.upper[sl], hi)
        if self.lower[sl][0] > self.upper[sl][0]:
            raise ValueError(f"{role} ({self.skeleton.names[self.joint[role]]}): the rig's range of its hinge "
                             "lies outside the joint's limits")

    def _pose_constants(self, translation_joint: str | None) -> None:
        """Constants turning anatomical rotations into skeleton pose rotations."""
        sk, wr = self.skeleton, self.rest_world_rot
        self._k = {}
        for r in self.roles:
            j = self.joint[r]
            ps = sk.parents[j]
            w_ps = wr[ps] if ps >= 0 else np.eye(3)
            if self.parent[r] is None:
                self._k[r] = sk.rest_rotations[j].T @ w_ps.T
            else:
                wp = wr[self.joint[self.parent[r]]]
                self._k[r] = sk.rest_rotations[j].T @ (wp.T @ w_ps).T @ self.A[self.parent[r]]
        self._role_joints = [self.joint[r] for r in self.roles]
        # a role whose skeleton parent hangs below another posed role than its model parent (3ds Max
        # Biped's clavicles under the neck, thighs under a spine joint): ``_k`` assumes the joints between
        # them stay at rest, so that role's rotation is corrected by what those joints turn (``_pose``)
        self._crossed = []
        for r in self.roles:
            if self.parent[r] is None:
                continue
            top, chain, j = self.joint[self.parent[r]], [], sk.parents[self.joint[r]]
            while j != top and j >= 0:
                chain.append(j)
                j = sk.parents[j]
            posed = [j for j in chain if j in self._role_joints]
            if posed and j == top:
                chain = chain[::-1]  # from the model parent's child down to the skeleton parent
                rest = np.eye(3)
                for c in chain:
                    rest = rest @ sk.rest_rotations[c]
                self._crossed.append((self.joint[r], sk.rest_rotations[self.joint[r]], chain, rest))
        # every role's swing and twist rotation vectors as one product q @ basis (compose_all)
        self._rotvec_basis = np.zeros((self.dof, 2, len(self.roles), 3))
        for i, r in enumerate(self.roles):
            axes, long = self.dof_axes[r], self._long[r]
            self._rotvec_basis[self.slices[r], 0, i] = np.where(long[:, None], 0.0, axes)
            self._rotvec_basis[self.slices[r], 1, i] = np.where(long[:, None], axes, 0.0)
        self._rotvec_basis = self._rotvec_basis.reshape(self.dof, -1)
        self._root_index = [i for i, r in enumerate(self.roles) if self.spec[r].kind == "root"]
        self._k_stack = np.stack([self._k[r] for r in self.roles])
        self._a_t_stack = np.stack([self.A[r].T for r in self.roles])
        pelvis = self.joint["pelvis"]
        self.translation_joint = pelvis if translation_joint is None else sk.index(translation_joint)
        tj = self.translation_joint
        if tj != pelvis and not sk.is_ancestor(tj, pelvis):
            raise ValueError(f"translation joint {sk.names[tj]} is not the pelvis or above it")
        parent = sk.parents[tj]
        self._translation_basis = wr[parent] if parent >= 0 else np.eye(3)
        self._pelvis_rest = self.rest_world_pos[pelvis]
        # the joints the model reads (roles, non-terminal link ends, the translation joint) and their
        # ancestors: the sub-skeleton ``forward(full=False)`` poses (fingers and face move nothing it measures)
        used = {*self._role_joints, tj, *(j for r, (s, e) in self.link.items()
                                          for j in (*s, *(() if r in self.terminal else e)))}
        used |= {a for j in used for a in sk.ancestors(j)}
        self._used_joints = np.array(sorted(used), int)
        self._used_skeleton = sk.subset(self._used_joints)
        where = {int(j): i for i, j in enumerate(self._used_joints)}
        self._used_roles = [where[j] for j in self._role_joints]
        self._used_translation = where[tj]
        #: the joints the model neither poses nor measures (fingers, face, eyes): ``to_pose`` leaves them at rest
        self.free_joints = np.setdiff1d(np.arange(len(sk)), self._used_joints)

    # --- angles <-> rotations -----------------------------------------------------

    def compose(self, role: str, values: np.ndarray) -> np.ndarray:
        """(N, 3, 3) rotations Q from a role's DOF values (N, k), radians.

        Q = swing @ twist about the role's own link; the root (pelvis) is
        ``yaw @ tilt`` instead: the heading about the vertical first, then the
        tilts about the body's own heading frame, so turning a pose about the
        vertical changes its yaw only (a problem turned about the vertical
        has the same pelvis tilts, rewards and search).
        """
        swing, twist = self._swing_twist_vectors(role, values)
        mats = from_rotvec(np.stack([swing, twist]))  # one batched rotation
        return self._combine(role, mats[0], mats[1])

    def _swing_twist_vectors(self, role: str, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Swing and twist rotation vectors (..., 3) of a role's DOF values (..., k)."""
        comps = values[..., None] * self.dof_axes[role]
        long = self._long[role]
        return comps[..., ~long, :].sum(-2), comps[..., long, :].sum(-2)

    def _combine(self, role: str, swing: np.ndarray, twist: np.ndarray) -> np.ndarray:
        return twist @ swing if self.spec[role].kind == "root" else swing @ twist

    def compose_all(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """``compose`` of every role at once: role -> (N, 3, 3)."""
        stack = self._compose_stack(q)
        return {r: stack[:, i] for i, r in enumerate(self.roles)}

    def _compose_stack(self, q: np.ndarray) -> np.ndarray:
        """(N, R, 3, 3) ``compose`` of every role (``roles`` order): one product for the rotation
        vectors, one batched rotation."""
        mats = from_rotvec((q @ self._rotvec_basis).reshape(len(q), 2, len(self.roles), 3))
        swing, twist = mats[:, 0], mats[:, 1]
        out = swing @ twist
        out[:, self._root_index] = twist[:, self._root_index] @ swing[:, self._root_index]
        return out

    def decompose(self, role: str, rotations: np.ndarray, clamp: bool = True) -> np.ndarray:
        """A role's DOF values (N, k) from rotations Q (N, 3, 3): swing-twist, then projection.

        DOF the role lacks are dropped (twist for swing joints, all but the
        hinge component for hinges); ``clamp`` applies the joint limits. The
        root splits ``yaw @ tilt`` (``compose``): Q.T = tilt.T @ yaw.T.
        """
        sp = self.spec[role]
        if sp.kind == "root":
            swing, twist = swing_twist(np.swapaxes(rotations, -1, -2), self.twist_axis[role])
            swing, twist = -swing, -twist
        else:
            swing, twist = swing_twist(rotations, self.twist_axis[role])
        rotvec = swing + twist[:, None] * self.twist_axis[role]
        values = rotvec @ self.dof_axes[role].T
        sl = self.slices[role]
        return np.clip(values, self.lower[sl], self.upper[sl]) if clamp and sp.kind != "root" else values

    def frames(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World anatomical frames E (N, 3, 3) per role from model DOF ``q`` (N, D)."""
        out, rel = {}, self.compose_all(q)
        for r in self.roles:
            out[r] = rel[r] if self.parent[r] is None else out[self.parent[r]] @ rel[r]
        return out

    def heading(self, q: np.ndarray) -> np.ndarray:
        """(N, 3, 3) the body's heading frames of poses ``q`` (N, D): the rotation about the vertical
        by ``heading_yaw``."""
        return about_vertical(self.heading_yaw(q))

    def heading_yaw(self, q: np.ndarray) -> np.ndarray:
        """(N,) radians about the vertical that take +Z to the pelvis's forward in poses ``q`` (N, D)
        (from its left-right axis, so a pitched or bent pelvis keeps it)."""
        left = self.compose("pelvis", q[:, self.slices["pelvis"]])[:, :, 0]
        return np.arctan2(-left[:, 2], left[:, 0])

    def anatomical_frames(self, world_rot: np.ndarray) -> dict[str, np.ndarray]:
        """World anatomical frames E = W @ A per role from skeleton world rotations (N, J, 3, 3)."""
        return {r: world_rot[:, self.joint[r]] @ self.A[r] for r in self.roles}

    def to_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Skeleton pose rotations (N, J, 3, 3) and translations (N, J, 3) from ``q`` (N, D)."""
        return self._pose(np.atleast_2d(q), len(self.skeleton), self._role_joints, self.translation_joint)

    def _pose(self, q: np.ndarray, joints: int, roles, translation: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose rotations (N, joints, 3, 3) and translations (N, joints, 3) of ``q`` (N, D), the roles'
        rotations at indices ``roles`` and the root translation at ``translation``."""
        n = len(q)
        rot = np.broadcast_to(np.eye(3), (n, joints, 3, 3)).copy()
        trans = np.zeros((n, joints, 3))
        rot[:, roles] = self._k_stack @ self._compose_stack(q) @ self._a_t_stack
        if self._crossed:
            at = {int(j): roles[k] for k, j in enumerate(self._role_joints)}  # the role joints' indices in rot
            for j, rest_j, chain, rest in self._crossed:
                turned = np.broadcast_to(np.eye(3), (n, 3, 3))
                for c in chain:  # the chain as posed (joints that are not roles stay at rest)
                    turned = turned @ (self.skeleton.rest_rotations[c] @ rot[:, at[c]] if c in at
                                       else self.skeleton.rest_rotations[c])
                d = rest.T @ turned  # how far the skeleton parent turned from the rest chain, in its frame
                rot[:, at[j]] = rest_j.T @ np.swapaxes(d, 1, 2) @ rest_j @ rot[:, at[j]]
        trans[:, translation] = (q[:, :3] - self._pelvis_rest) @ self._translation_basis
        return rot, trans

    def from_frames(self, targets: dict[str, np.ndarray], pelvis_pos: np.ndarray, clamp: bool = True,
                    directions: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Model DOF (N, D) that best follow desired world anatomical frames.

        Walks the model tree: each joint takes the rotation from its parent's
        *achieved* frame to its target, projected to its DOF and limits, so
        children compensate what a parent could not do. A hinge with a desired
        world link direction in ``directions`` takes the angle that brings its
        link closest to it instead. Roles absent from ``targets`` keep their
        parent's orientation (``Q = I``).
        """
        n = len(pelvis_pos)
        q = np.zeros((n, self.dof))
        q[:, :3] = pelvis_pos
        directions = directions or {}
        achieved = {}
        for r in self.roles:
            parent = np.eye(3) if self.parent[r] is None else achieved[self.parent[r]]
            if self.spec[r].kind == "hinge" and r in directions and r in self.axes:
                vals = self._hinge_angle(r, np.einsum("nba,nb->na", parent, directions[r]), clamp)
            elif r in targets:
                vals = self.decompose(r, np.swapaxes(parent, -1, -2) @ targets[r], clamp)
            else:
                vals = np.zeros((n, len(self.spec[r].dof_names)))
            q[:, self.slices[r]] = vals
            achieved[r] = parent @ self.compose(r, vals)
        return q

    def _hinge_angle(self, role: str, direction: np.ndarray, clamp: bool) -> np.ndarray:
        """(N, 1) hinge angle turning the role's link closest to ``direction`` (parent's anatomical frame)."""
        axis = self.dof_axes[role][0]
        p0 = self.axes[role][0] - (self.axes[role][0] @ axis) * axis
        p1 = direction - (direction @ axis)[:, None] * axis
        angle = np.arctan2(np.cross(p0, p1) @ axis, p1 @ p0)[:, None]
        sl = self.slices[role]
        return np.clip(angle, self.lower[sl], self.upper[sl]) if clamp else angle

    def from_pose(self, world_rot: np.ndarray, world_pos: np.ndarray, clamp: bool = True) -> np.ndarray:
        """Model DOF (N, D) of poses of this skeleton (its own world rotations/positions)."""
        return self.from_frames(self.anatomical_frames(world_rot), world_pos[:, self.joint["pelvis"]], clamp)

    def forward(self, q: np.ndarray, full: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Batched FK: world rotations (N, J, 3, 3) and positions (N, J, 3) from ``q`` (N, D).

        ``full=False`` poses only the joints the model reads (its roles, their links' ends and their
        ancestors: 25 of a CMU skeleton's 38 joints, under a sixth of the Rigify metarig's 198): the
        others are NaN. The solver's inner loops use it.
        """
        if full:
            rot, trans = self.to_pose(q)
            return forward_kinematics(self.skeleton, rot, trans)
        q = np.atleast_2d(q)
        n, used = len(q), self._used_joints
        sub_rot, sub_pos = forward_kinematics(self._used_skeleton, *self._pose(q, len(used), self._used_roles,
                                                                                self._used_translation))
        world_rot = np.full((n, len(self.skeleton), 3, 3), np.nan)
        world_pos = np.full((n, len(self.skeleton), 3), np.nan)
        world_rot[:, used], world_pos[:, used] = sub_rot, sub_pos
        return world_rot, world_pos

    def limit_slack(self, world_rot: np.ndarray) -> np.ndarray:
        """(N, K) radians by which poses with world rotations ``world_rot`` (N, J, 3, 3; ``forward``'s,
        ``full=False`` will do) lie inside each bound of the rig's limits (:class:`RigLimit`; negative:
        beyond it): per limited role and axis, ``upper - angle`` and ``angle - lower``. K is 0 on a rig
        that limits nothing."""
        out = [np.zeros((len(world_rot), 0))]
        for r in self.limits:
            j = self.joint[r]
            p = self.skeleton.parents[j]
            local = self.skeleton.rest_rotations[j].T @ (world_rot[:, j] if p < 0
                                                         else np.swapaxes(world_rot[:, p], 1, 2) @ world_rot[:, j])
            out.append(self.limits[r].slack(local))
        return np.concatenate(out, axis=1)

    def role_limit_slack(self, role: str, values: np.ndarray) -> np.ndarray:
        """(N, K_role) ``limit_slack``'s columns of one limited role from its own DOF values (N, k),
        radians: its pose rotation as ``to_pose`` sets it (exact but for a role posed under another
        posed role than its model parent, whose rotation also depends on the joints between)."""
        return self.limits[role].slack(self._local(role, values))

    def into_limits(self, q: np.ndarray, rounds: int = 1) -> np.ndarray:
        """Poses ``q`` (N, D) or (D,) with each limited role turned into the rig's range as the rig
        itself would turn it (:class:`RigLimit`: its Euler angles clipped), then read back as the role's
        DOF within the model's limits (a swing role drops the twist that may leave, so it ends about
        inside). A joint with several limits (``RigLimit.also``) may end outside an earlier one, as on
        the rig: up to ``rounds`` turns in all, while it does, bring it inside them all (alternating
        projections). ``q`` itself on a rig that limits nothing."""
        if not self.limits:
            return q
        out = np.array(q, dtype=float)
        flat = np.atleast_2d(out)
        for r, limit in self.limits.items():
            local = self._local(r, flat[:, self.slices[r]])
            for _ in range(rounds if limit.also else 1):
                local = limit.clamp(local)
                if limit.slack(local).min(initial=0.0) >= 0.0:
                    break
            flat[:, self.slices[r]] = self.decompose(r, self._k[r].T @ local @ self.A[r])
        return out

    def _local(self, role: str, values: np.ndarray) -> np.ndarray:
        """(N, 3, 3) ``role``'s pose rotation (as ``to_pose`` sets it, crossed roles aside) from its DOF values."""
        return self._k[role] @ self.compose(role, values) @ self.A[role].T


    def describe(self) -> dict:
        """Roles, DOF and parts as plain data (for ``inspect``)."""
        parts = {}
        for name, (roles, (a, b)) in PARTS.items():
            present = [r for r in roles if r in self.joint]
            parts[name] = {"roles": {r: self.skeleton.names[self.joint[r]] for r in present},
                           "dof": int(sum(len(self.spec[r].dof_names) for r in present)),
                           "axis": [a, b]}
        return {"dof": self.dof, "joint_angles": self.dof - 6, "parts": parts}


def _minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector ``a`` to unit vector ``b`` (``least_turn``)."""
    return least_turn(np.tile(a, (3, 1)), np.tile(b, (3, 1)), np.eye(3)).T


def hinge_axis(upper: np.ndarray, lower: np.ndarray, fallback: np.ndarray,
               straight: float = np.radians(3.0), bent: float = np.radians(15.0)) -> np.ndarray:
    """Hinge axis (N, 3) of a two-segment limb: the limb plane's normal.

    The normal ``upper x lower`` is signed to agree with ``fallback`` (the
    limb's previous hinge axis), so a slightly hyperextended limb keeps its
    side; between ``straight`` and ``bent`` (radians) the axis blends from
    the fallback to the plane normal, avoiding flips of a near-straight limb.
    """
    c = np.cross(upper, lower)
    bend = np.arctan2(np.linalg.norm(c, axis=-1), np.sum(upper * lower, axis=-1))
    c = normalize(c) * np.where(np.sum(c * fallback, -1, keepdims=True) < 0, -1.0, 1.0)
    w = np.clip((bend - straight) / (bent - straight), 0.0, 1.0)[:, None]
    return normalize(w * c + (1 - w) * normalize(fallback))
