"""Canonical humanoid roles (pelvis, chest, left_hand, ...) found on any skeleton.

Detection uses names first, then the hierarchy and the rest pose:

* Names are normalised: a namespace (anything up to the last ``:``, e.g.
  ``mixamorig7:``) and the prefixes ``CC_Base_``, ``DEF-``, ``ORG-``, ``MCH-`` are
  dropped and the rest is split into words at separators, case changes and digits.
  A word ``L``/``l``/``Left``/``left`` (``R``, ``Right``) gives the side, wherever it
  stands (``hand.L``, ``hand_l``, ``L_Hand``, ``l_hand``, ``CC_Base_L_Hand``,
  ``LeftHand``, ``HandLeft``, ``leftarm``, CMU's ``LHipJoint``); the other words, less digits
  and filler (``jnt``, ``joint``, ``bone``, ``bip``, VRM's ``J``, a centre ``C``, Daz's
  ``Bend``), make the *stem* (``LeftUpLeg`` -> ``upleg``) that must equal one of a
  role's keywords.
* Never a candidate: end sites, ``MCH-`` bones and bones with a control or
  helper word (ik, fk, pole, target, tweak, ctrl, helper, share, end, nub, ...);
  twist/roll bones are a last resort (the CC neck is ``CC_Base_NeckTwist01``).
  Candidates rank by keyword (``hip`` only as the thigh's last one), then depth,
  so a Blender ``.001`` segment (Rigify ``DEF-upper_arm.L.001``) never beats the
  bone above it that it continues.
* Limbs come from the names, hand/foot first, each next bone up an ancestor of
  the one below (so ``LeftForeArm`` is never an upper arm and CMU's
  ``LHipJoint`` loses to ``LeftUpLeg``); an upper arm or thigh no name gives is
  the bone the forearm or shin hangs from (twist bones skipped: Maya's
  ``L_shoulder_jnt`` above ``L_elbow_jnt``). The trunk comes from the hierarchy:
  pelvis = lowest common ancestor of thighs and upper arms (or, when that is a
  spine-named joint on a pelvis-named one, that one: 3ds Max Biped hangs the
  thighs off ``Bip01 Spine``); chest = lowest common
  ancestor of the upper arms (going above neck-named joints: 3ds Max Biped hangs
  the clavicles off the neck); spine = the first joint after the pelvis towards
  the chest; head = the shallowest head-named joint below the chest, else the top
  of the trunk chain above it (it stops under a face bone or a fork: Rigify's
  ``spine.006``); neck = the neck-named (else first) joint from chest to head;
  shoulder = the shoulder-named (else last) joint from chest to upper arm.
* Sides the names do not give come from the rest pose in the character's own
  frame: up = feet -> upper arms, forward = feet -> toes, left = up x forward
  (CMU: up +Y, forward +Z, so left is +X). Where that frame is clear, named sides
  are checked too and a bone on the wrong side gives a ``UserWarning``.
* A Rigify-generated rig (``DEF-`` bones beside ``ORG-``/``MCH-`` ones) maps to its
  ``DEF-`` bones, the ones the mesh follows. Rigify parents some of them to ORG
  bones (``DEF-thigh.L`` under ``ORG-spine``), so here a DEF bone under ``ORG-x``
  counts as a child of ``DEF-x``; the ORG bones themselves hang under controls and
  form no tree.

Roles are validated: every limb ancestor-ordered (shoulder -> upper arm ->
forearm -> hand, thigh -> shin -> foot -> toe), the chest above the shoulders,
pelvis -> spine -> chest -> neck -> head.
"""

from __future__ import annotations

import os
import re
import warnings

import numpy as np

from .bvh import joint_name
from .errors import DataPoseError, closest, short
from .targets import read_json

ROLES: tuple[str, ...] = (
    "pelvis", "spine", "chest", "neck", "head",
    "left_shoulder", "left_upper_arm", "left_forearm", "left_hand",
    "right_shoulder", "right_upper_arm", "right_forearm", "right_hand",
    "left_thigh", "left_shin", "left_foot", "left_toe",
    "right_thigh", "right_shin", "right_foot", "right_toe",
)
OPTIONAL_ROLES: frozenset[str] = frozenset(
    {"spine", "neck", "left_shoulder", "right_shoulder", "left_toe", "right_toe"})

_SIDES = ("left", "right")
_LIMB_KINDS = ("shoulder", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")
#: stem keywords per role kind, best first.
_KEYWORDS = {
    "shoulder": ("shoulder", "clavicle", "collar"),
    "upper_arm": ("upperarm", "uparm", "arm", "shldr"),
    "forearm": ("forearm", "lowerarm", "elbow"),
    "hand": ("hand", "wrist"),
    "thigh": ("upleg", "upperleg", "thigh", "hip"),
    "shin": ("leg", "lowerleg", "calf", "shin", "knee"),
    "foot": ("foot", "ankle"),
    "toe": ("toebase", "toe", "toes", "ball"),
    "neck": ("neck",),
    "head": ("head",),
}
#: stems that name the pelvis itself (not ``root``: a root bone may stand on the floor)
_PELVIS_NAMES = ("pelvis", "hip", "hips")
#: words only used to suggest candidates for a missing trunk role.
_HINTS = {"pelvis": ("pelvis", "hip", "root"), "spine": ("spine", "waist", "abdomen", "back"),
          "chest": ("chest", "spine", "torso")}
_CONTROL = frozenset({"ik", "fk", "pole", "target", "tweak", "ctrl", "ctl", "control", "mch", "vis",
                      "helper", "share", "end", "nub"})
_LAST_RESORT = frozenset({"twist", "roll"})
#: words that say nothing of the role: joint and rig markers (VRM's ``J_Bip_``), a centre side (``C_``),
#: Daz's ``Bend`` (``lShldrBend``: the upper arm; its ``Twist`` bone is a last resort)
_FILLER = frozenset({"jnt", "joint", "bone", "bn", "bip", "j", "c", "bend"})
_FACE = frozenset({"face", "facial", "jaw", "eye", "eyes", "teeth", "tongue", "nose", "lip", "brow", "ear",
                   "cheek", "chin", "forehead", "lid", "hair"})
_PREFIXES = ("CC_Base_", "DEF-", "ORG-", "MCH-")
_WORD = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")


class MappingError(DataPoseError):
    """A mapping that cannot be made or is wrong.

    ``missing`` maps each role that could not be detected to a few candidate
    bone names (empty for explicit mappings that are invalid); ``found``, the
    roles that were (role -> bone name), when some are missing.
    """

    def __init__(self, message: str, missing: dict[str, list[str]] | None = None,
                 found: dict[str, str] | None = None):
        super().__init__(message)
        self.missing = dict(missing or {})
        self.found = dict(found or {})


def _split_role(role: str) -> tuple[str | None, str]:
    side, _, kind = role.partition("_")
    return (side, kind) if side in _SIDES else (None, role)


def _chains():
    """Role chains whose mapped bones must each be an ancestor of the next."""
    yield ("pelvis", "spine", "chest", "neck", "head")
    for s in _SIDES:
        yield ("chest", f"{s}_shoulder", f"{s}_upper_arm", f"{s}_forearm", f"{s}_hand")
        yield ("pelvis", f"{s}_thigh", f"{s}_shin", f"{s}_foot", f"{s}_toe")


def _shared_prefix(names) -> str:
    """The start every name shares, up to and including its last separator (``_``, ``.``, ``-``, a space
    or ``:``); "" for fewer than two names."""
    if len(names) < 2:
        return ""
    common = os.path.commonprefix(list(names))
    cut = max(common.rfind(c) for c in "_.- :")
    return common[:cut + 1] if cut >= 0 and all(len(n) > cut + 1 for n in names) else ""


def _parse(name: str) -> tuple[str | None, str, bool, bool]:
    """(side, stem, is a control/helper bone, is a twist/roll bone) of a bone name."""
    base = name.rsplit(":", 1)[-1]
    mch = base.startswith("MCH-")
    base = next((base[len(p):] for p in _PREFIXES if base.startswith(p)), base)
    sides, words = set(), []
    for w in (w.lower() for w in _WORD.findall(base)):
        for word, side in (("left", "left"), ("right", "right"), ("l", "left"), ("r", "right")):
            if w == word or (len(word) > 1 and word in w):
                sides.add(side)
                w = w.replace(word, "")
        if w:
            words.append(w)
    stem = "".join(w for w in words if not w.isdigit() and w not in _FILLER | _LAST_RESORT)
    control = mch or not _CONTROL.isdisjoint(words)
    return (sides.pop() if len(sides) == 1 else None), stem, control, not _LAST_RESORT.isdisjoint(words)


class _Rig:
    """A skeleton as seen for role detection: parsed names, the tree used, rest positions."""

    def __init__(self, skeleton):
        names = self.names = tuple(skeleton.names)
        self.index = {n: i for i, n in enumerate(names)}
        shared = len(_shared_prefix(names))  # MotionBuilder's ``Character1_``, an exporter's ``Armature_``
        parsed = [_parse(n[shared:]) for n in names]
        self.named_side = [p[0] for p in parsed]  # as the names say (``side`` adds the rest pose's)
        self.side = list(self.named_side)
        self.stem = [p[1] for p in parsed]
        generated = (any(n.startswith("DEF-") for n in names)
                     and any(n.startswith(("ORG-", "MCH-")) for n in names))
        self.parents = self._deform_parents(skeleton.parents) if generated else [int(p) for p in skeleton.parents]
        self._tree()
        self.usable = [not (e or p[2] or (generated and not n.startswith("DEF-")))
                       for n, e, p in zip(names, skeleton.end_site, parsed)]
        self.last_resort = [p[3] for p in parsed]
        self.pos = skeleton.rest_pose()[1]
        below_sum, self.size = self.pos.copy(), np.zeros(len(names))  # subtree sums, self included
        for j in reversed(self._preorder):  # children before parents
            p = self.parents[j]
            if p >= 0:
                below_sum[p] += below_sum[j]
                self.size[p] += self.size[j] + 1
        self.subtree_mean = below_sum / (self.size + 1)[:, None]
        self.candidates = {kind: self._candidates(kind) for kind in _KEYWORDS}
        self.frame = self._frame()
        if self.frame is not None:  # sides of the limb candidates the names leave open
            for j in {j for kind in _LIMB_KINDS for j in self.candidates[kind]}:
                self.side[j] = self.side[j] or self.geometric_side(j)

    def _tree(self) -> None:
        """Children, depths and depth-first entry/exit numbers of the tree ``self.parents`` (linear
        time, no recursion), so that ancestry is a constant-time test. A joint on a parent cycle (a
        Rigify rig's DEF bones can point at each other's ORG bones) is cut from its parent."""
        n = len(self.names)
        self.children = [[] for _ in range(n)]
        for j, p in enumerate(self.parents):
            if p >= 0:
                self.children[p].append(j)
        self.depth, self._enter, self._exit = [0] * n, [-1] * n, [0] * n
        self._preorder, clock = [], 0
        for start in [j for j in range(n) if self.parents[j] < 0] + list(range(n)):
            if self._enter[start] >= 0:
                continue
            if self.parents[start] >= 0:  # unreached from any root: on or below a cycle
                self.children[self.parents[start]].remove(start)
                self.parents[start] = -1
            stack = [(start, False)]
            while stack:
                j, done = stack.pop()
                if done:
                    self._exit[j] = clock
                    continue
                self._enter[j], clock = clock, clock + 1
                self._preorder.append(j)
                self.depth[j] = 0 if self.parents[j] < 0 else self.depth[self.parents[j]] + 1
                stack.append((j, True))
                stack.extend((c, False) for c in reversed(self.children[j]) if self._enter[c] < 0)

    def is_above(self, a: int | None, j: int) -> bool:
        """True if ``a`` is a strict ancestor of ``j``."""
        return a is not None and self._enter[a] < self._enter[j] and self._exit[j] <= self._exit[a]

    def ancestors(self, j: int) -> list[int]:
        """``j``'s parent, its parent, ... up to the root."""
        out, p = [], self.parents[j]
        while p >= 0:
            out.append(p)
            p = self.parents[p]
        return out

    def _deform_parents(self, parents) -> list[int]:
        """Rigify-generated rig: a DEF bone's parent is the nearest ancestor that is
        (or, for ``ORG-x``, has the counterpart ``DEF-x``) a DEF bone other than itself."""
        out = [int(p) for p in parents]
        # per joint, the DEF bone it stands for (itself, or DEF-x for ORG-x), and the nearest
        # ancestor-or-self standing for one (the skeleton's parents come before their children)
        stands = [-1] * len(out)
        nearest = [-1] * len(out)
        for j, name in enumerate(self.names):
            target = self.index.get("DEF-" + name[4:] if name.startswith("ORG-") else name, -1)
            stands[j] = target if target >= 0 and self.names[target].startswith("DEF-") else -1
            nearest[j] = j if stands[j] >= 0 else (nearest[out[j]] if out[j] >= 0 else -1)
        for j, name in enumerate(self.names):
            if not name.startswith("DEF-"):
                continue
            k = nearest[parents[j]] if parents[j] >= 0 else -1
            while k >= 0 and stands[k] == j:  # ORG-x above DEF-x stands for DEF-x itself: go on up
                k = nearest[parents[k]] if parents[k] >= 0 else -1
            out[j] = stands[k] if k >= 0 else -1
        return out

    def _candidates(self, kind: str) -> list[int]:
        """Usable bones whose stem is a keyword of ``kind``, best first: twist/roll
        bones last, then by keyword, then the shallowest; for a hand or foot the shallowest before the
        keyword (SMPL's ``left_wrist`` carries its ``left_hand``, the palm, as its ``left_ankle`` does
        ``left_foot``, the toes: the hand and foot are where the wrist and ankle are)."""
        keywords = _KEYWORDS[kind]
        ends = kind in ("hand", "foot")
        ranked = sorted((self.last_resort[j], *((self.depth[j], keywords.index(self.stem[j])) if ends
                                                 else (keywords.index(self.stem[j]), self.depth[j])), j)
                        for j in range(len(self.names)) if self.usable[j] and self.stem[j] in keywords)
        return [r[-1] for r in ranked]

    def lca(self, joints) -> int | None:
        return next((a for a in [joints[0], *self.ancestors(joints[0])]
                     if all(a == j or self.is_above(a, j) for j in joints[1:])), None)

    def path(self, a: int | None, j: int | None) -> list[int]:
        """Usable joints strictly between ancestor ``a`` and ``j``, top-down ([] if not an ancestor)."""
        if a is None or j is None or not self.is_above(a, j):
            return []
        out, p = [], self.parents[j]
        while p != a:
            if self.usable[p]:
                out.append(p)
            p = self.parents[p]
        return out[::-1]

    def _frame(self):
        """(left axis, centre, height) of the rest pose, or None where it is unclear."""
        feet, arms = self.candidates["foot"], self.candidates["upper_arm"]
        if not feet or not arms:
            return None
        up = self.pos[arms].mean(axis=0) - self.pos[feet].mean(axis=0)
        height = np.linalg.norm(up)
        if height == 0:
            return None
        up /= height
        forward, total = np.zeros(3), 0.0
        for f in feet:
            toe = next((t for t in self.candidates["toe"] if self.is_above(f, t)), None)
            d = (self.pos[toe] if toe is not None else self.subtree_mean[f]) - self.pos[f]
            forward += d - (d @ up) * up
            total += np.linalg.norm(d)
        if not np.linalg.norm(forward) > 0.3 * total:
            return None  # e.g. CC BVH rest pose: every bone points up
        centre = self.lca(feet + arms)
        if centre is None:
            return None
        return np.cross(up, forward / np.linalg.norm(forward)), self.pos[centre], height

    def geometric_side(self, j: int) -> str | None:
        """Side of bone ``j`` (its subtree) in the rest pose, None if on the midline or unclear."""
        if self.frame is None:
            return None
        left, centre, height = self.frame
        lateral = (self.subtree_mean[j] - centre) @ left
        return None if abs(lateral) < 0.02 * height else ("left" if lateral > 0 else "right")

    def pick(self, kind: str, side: str | None, top: int | None = None, bottom: int | None = None):
        """Best candidate of ``kind`` on ``side`` below ``top`` and above ``bottom``."""
        return next((j for j in self.candidates[kind] if self.side[j] == side
                     and (top is None or self.is_above(top, j))
                     and (bottom is None or self.is_above(j, bottom))), None)


def _detect(rig: _Rig, fixed: dict[str, int | None]) -> dict[str, int | None]:
    """Role -> joint index (None where not found); ``fixed`` roles are taken as given."""
    m = dict(fixed)

    def known(roles):
        return next((m[r] for r in roles if m.get(r) is not None), None)

    for side in _SIDES:  # hand / foot first, toe last
        for chain, order in ((("upper_arm", "forearm", "hand"), (2, 1, 0)),
                             (("thigh", "shin", "foot", "toe"), (2, 1, 0, 3))):
            roles = [f"{side}_{kind}" for kind in chain]
            for k in order:
                if roles[k] not in m:
                    m[roles[k]] = rig.pick(chain[k], side, known(reversed(roles[:k])), known(roles[k + 1:]))
            if chain[-1] == "toe" and m[roles[3]] is None and roles[3] not in fixed:  # SMPL's ankle -> foot
                m[roles[3]] = rig.pick("foot", side, m[roles[2]])  # (the toes): a foot-named bone below the foot
            if m[roles[0]] is None and m[roles[1]] is not None and roles[0] not in fixed:
                # no name says it (Maya's joint-location names: L_shoulder_jnt -> L_elbow_jnt): the bone
                # the middle one hangs from, twist bones skipped
                m[roles[0]] = next((a for a in rig.ancestors(m[roles[1]])
                                    if rig.usable[a] and not rig.last_resort[a]), None)

    arms = [m[f"{s}_upper_arm"] for s in _SIDES]
    roots = arms + [m[f"{s}_thigh"] for s in _SIDES]
    if "pelvis" not in m:
        pelvis = rig.lca(roots) if None not in roots else None
        # 3ds Max Biped hangs the thighs off its spine joint: the pelvis is then the pelvis-named joint it
        # hangs from, when that stands no lower than the hips (not a floor bone named so)
        if pelvis is not None and rig.stem[pelvis] in _HINTS["spine"] and rig.parents[pelvis] >= 0:
            parent, hips = rig.parents[pelvis], rig.pos[roots[2:]].mean(0)
            if (rig.stem[parent] in _PELVIS_NAMES and rig.usable[parent]
                    and (rig.pos[parent] - hips) @ (rig.pos[roots[:2]].mean(0) - hips) >= 0):
                pelvis = parent
        m["pelvis"] = pelvis
    if "chest" not in m:
        chest = rig.lca(arms) if None not in arms else None
        while chest is not None and rig.stem[chest] in _KEYWORDS["neck"] and rig.parents[chest] >= 0:
            chest = rig.parents[chest]
        m["chest"] = chest
    chest = m["chest"]
    if "spine" not in m:
        m["spine"] = next(iter(rig.path(m["pelvis"], chest)), None)
    if "head" not in m:
        m["head"] = _find_head(rig, chest, [a for a in arms if a is not None])
    if "neck" not in m:
        path = rig.path(chest, m["head"])
        m["neck"] = next((j for j in rig.candidates["neck"] if j in path), path[0] if path else None)
    for side in _SIDES:
        if f"{side}_shoulder" not in m:
            path = rig.path(chest, m[f"{side}_upper_arm"])
            m[f"{side}_shoulder"] = next((j for j in rig.candidates["shoulder"] if j in path),
                                         path[-1] if path else None)
    return m


def _find_head(rig: _Rig, chest: int | None, arms: list[int]) -> int | None:
    """The shallowest unsided head-named joint below the chest and outside the arms,
    else the top of the chain of unsided joints going up from the chest."""
    if chest is None:
        return None

    def central(j):
        return rig.side[j] is None and not any(a == j or rig.is_above(a, j) for a in arms)

    named = [j for j in rig.candidates["head"] if rig.is_above(chest, j) and central(j)]
    if named:
        return named[0]
    kids = [c for c in rig.children[chest] if rig.usable[c] and central(c)
            and not any(rig.is_above(c, a) for a in arms)]
    if not kids:
        return None
    j = max(kids, key=lambda c: rig.size[c])
    while True:
        kids = [c for c in rig.children[j] if rig.usable[c] and rig.side[c] is None]
        if len(kids) != 1 or rig.stem[kids[0]] in _FACE:
            return j
        j = kids[0]


def _suggest(rig: _Rig, m: dict[str, int | None], role: str) -> list[str]:
    """Up to 8 bones that might play ``role``: unmapped bones where it should sit
    in the hierarchy, then bones whose stem contains one of its keywords."""
    side, kind = _split_role(role)
    taken = {j for j in m.values() if j is not None}
    chain = next(c for c in _chains() if role in c)
    k = chain.index(role)
    top = next((m[r] for r in reversed(chain[:k]) if m.get(r) is not None), None)
    bottom = next((m[r] for r in chain[k + 1:] if m.get(r) is not None), None)
    if top is not None and bottom is not None:
        region = rig.path(top, bottom)
    elif top is not None:
        region = rig.children[top]
    else:
        region = rig.ancestors(bottom)[:3] if bottom is not None else []
    words = _KEYWORDS.get(kind, ()) + _HINTS.get(kind, ())
    named = [j for j in range(len(rig.names))
             if rig.side[j] in (side, None) and any(w in rig.stem[j] for w in words)]
    out = dict.fromkeys(j for j in [*region, *named] if rig.usable[j] and j not in taken)
    return [rig.names[j] for j in list(out)[:8]]


def _check_structure(rig: _Rig, m: dict[str, int | None]) -> list[str]:
    problems = []
    for chain in _chains():
        upper = None
        for role in chain:
            j = m.get(role)
            if j is None:
                continue
            if upper is not None and not rig.is_above(m[upper], j):
                problems.append(f"{role} {rig.names[j]!r} is not below {upper} {rig.names[m[upper]]!r}")
            upper = role
    used: dict[int, str] = {}
    for role in ROLES:
        j = m.get(role)
        if j is not None and j in used:
            problems.append(f"{role} and {used[j]} are both {rig.names[j]!r}")
        elif j is not None:
            used[j] = role
    return list(dict.fromkeys(problems))


def _check_sides(rig: _Rig, m: dict[str, int | None], detected) -> None:
    """Warn about detected side roles whose bone lies on the other side of the rest pose."""
    wrong = [f"{role} {rig.names[m[role]]!r}" for role in detected
             if m.get(role) is not None and _split_role(role)[0] is not None
             and rig.geometric_side(m[role]) not in (None, _split_role(role)[0])]
    if wrong:
        warnings.warn("bones on the other side of the character than their names say (rest pose): "
                      + ", ".join(wrong), UserWarning, stacklevel=3)


def _did_you_mean(word, choices) -> str:
    close = closest(word, choices)
    return f" (did you mean {close!r}?)" if close else ""


def _wrong_sides(rig: _Rig, explicit: dict[str, int]) -> list[str]:
    """Explicit side roles on a bone of the other side: the bone's name says the other side, or it
    says none and the rest pose puts the bone on the other side (a left/right swap)."""
    out = []
    for role, j in explicit.items():
        side = _split_role(role)[0]
        named = rig.named_side[j]
        found = named or rig.geometric_side(j)
        if side is not None and found not in (None, side):
            how = "its name says" if named else "it lies on the"
            out.append(f"{role} {rig.names[j]!r}: {how} {found} side (left and right swapped?)")
    return out


def resolve_mapping(skeleton, explicit: dict | None = None) -> dict[str, str | None]:
    """Role -> bone name for every role in :data:`ROLES` (None only for optional roles).

    ``explicit`` entries (role -> bone name or None) are taken as given (a name with spaces, as a
    BVH file writes it, is the joint read from it with underscores) and the
    rest is detected (using them as anchors); roles it gives are never reported
    missing. Unknown roles, bones not in the skeleton (both with the closest
    name as a suggestion), a required role set to None, a role on an End Site,
    a side role on a bone of the other side (its name's side, else its side in
    the rest pose: left and right swapped) and a mapping whose chains are not
    ancestor-ordered raise :class:`MappingError` naming the roles and bones. Detected sides that the rest
    pose contradicts give a ``UserWarning``.
    """
    explicit = dict(explicit or {})
    rig = _Rig(skeleton)
    # a name as a BVH file spells it ("Bip01 L Hand") is the joint read from it (``bvh.joint_name``)
    explicit = {role: joint_name(bone) if bone is not None and bone not in rig.index
                and joint_name(bone) in rig.index else bone for role, bone in explicit.items()}
    problems = [f"unknown role {short(role)}{_did_you_mean(role, ROLES)}" for role in explicit if role not in ROLES]
    problems += [f"{short(role)}: no bone named {short(bone)} in the skeleton{_did_you_mean(bone, rig.names)}"
                 for role, bone in explicit.items() if bone is not None and bone not in rig.index]
    problems += [f"{role} is required and cannot be null" for role, bone in explicit.items()
                 if bone is None and role in ROLES and role not in OPTIONAL_ROLES]
    problems += [f"{role}: {bone!r} is an End Site, which cannot rotate; map the joint above it"
                 for role, bone in explicit.items()
                 if role in ROLES and bone in rig.index and skeleton.end_site[rig.index[bone]]]
    problems += _wrong_sides(rig, {role: rig.index[bone] for role, bone in explicit.items()
                                   if role in ROLES and bone in rig.index})
    if problems:
        raise MappingError("invalid mapping: " + "; ".join(problems[:6])
                           + (f"; and {len(problems) - 6} more" if len(problems) > 6 else ""))
    m = _detect(rig, {role: None if bone is None else rig.index[bone] for role, bone in explicit.items()})
    missing = {role: _suggest(rig, m, role) for role in ROLES
               if m[role] is None and role not in OPTIONAL_ROLES}
    problems = _check_structure(rig, m)
    parts = []
    if missing and not any(missing.values()) and len(missing) == len(ROLES) - len(OPTIONAL_ROLES):
        parts.append(f"cannot map roles: no bone's name says a body part (none of the {len(missing)} required "
                     "roles has a candidate): is it a human skeleton? Map its bones by hand")
    elif missing:
        parts.append("cannot map roles: " + ", ".join(
            f"{role} (candidates: {', '.join(c)})" if c else f"{role} (no candidates)"
            for role, c in missing.items()))
    if problems:
        parts.append("invalid mapping: " + "; ".join(problems))
    if parts:
        raise MappingError("; ".join(parts), missing,
                           {role: rig.names[j] for role, j in m.items() if j is not None and role not in missing})
    _check_sides(rig, m, [role for role in ROLES if role not in explicit])
    return {role: None if m[role] is None else rig.names[m[role]] for role in ROLES}


def other_performers(skeleton, mapping: dict[str, str | None]) -> tuple[str, list[str]]:
    """The ROOT of the body ``mapping`` maps, and the other ROOTs whose trees hold, on each side, a hand
    below an upper arm and a foot below a thigh (named so): a BVH file of several performers
    (``resolve_mapping`` maps the first). A tree of wrist and ankle locators alone is no performer."""
    rig = _Rig(skeleton)

    def root(j: int) -> int:
        while rig.parents[j] >= 0:
            j = rig.parents[j]
        return j

    found: dict[int, set] = {}
    for kind, limb in (("hand", "upper_arm"), ("foot", "thigh")):
        above = set(rig.candidates[limb])
        for j in rig.candidates[kind]:
            side = rig.named_side[j]
            if side and any(a in above and rig.named_side[a] == side for a in rig.ancestors(j)):
                found.setdefault(root(j), set()).add((kind, side))
    mapped = root(rig.index[mapping["pelvis"]])
    return rig.names[mapped], [rig.names[r] for r, got in found.items() if r != mapped and len(got) == 4]


def load_mapping(path) -> dict[str, str | None]:
    """Read an explicit mapping: a JSON object ``{role: bone name or null}``.

    Only the form is checked here; :func:`resolve_mapping` checks the roles and
    bones against a skeleton.
    """
    data = read_json(path, MappingError)
    if not isinstance(data, dict) or not all(v is None or isinstance(v, str) for v in data.values()):
        raise MappingError(f"{path}: expected a JSON object {{role: bone name or null}}")
    return data
