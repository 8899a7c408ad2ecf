"""Skeleton and motion data classes and batched forward kinematics.

A skeleton is a tree of joints stored in topological order (a parent always
comes before its children). Each joint has a rest transform relative to its
parent: a translation ``offsets[j]`` (in the parent's frame, file units) and
a rotation ``rest_rotations[j]``. A pose adds, per joint, a rotation applied
after the rest rotation and a translation added to the offset::

    local_rotation[j]    = rest_rotations[j] @ pose_rotation[j]
    world_rotation[j]    = world_rotation[parent] @ local_rotation[j]
    world_position[j]    = world_position[parent]
                           + world_rotation[parent] @ (offsets[j] + pose_translation[j])

BVH skeletons have identity rest rotations (the all-zero-channel pose is the
rest pose); armatures from Blender carry their bone rest frames there. End
sites (BVH ``End Site``, leaf bone tails) are joints flagged ``end_site``
that never rotate. This module knows nothing of files or roles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint tree with its rest pose.

    Attributes:
        names: joint names, unique.
        parents: (J,) parent index per joint, -1 for the root(s); parent < child.
        offsets: (J, 3) rest translation of each joint in its parent's frame
            (file units; world position for a root).
        rest_rotations: (J, 3, 3) rest rotation of each joint relative to its
            parent (identity for BVH).
        end_site: (J,) True for end sites (no rotation of their own).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray = None
    end_site: np.ndarray = None
    _index: dict = field(init=False, repr=False, compare=False)
    _levels: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        n = len(self.names)
        parents = np.asarray(self.parents, dtype=int)
        offsets = np.asarray(self.offsets, dtype=float).reshape(n, 3)
        rest = (np.tile(np.eye(3), (n, 1, 1)) if self.rest_rotations is None
                else np.asarray(self.rest_rotations, dtype=float).reshape(n, 3, 3))
        end = (np.zeros(n, dtype=bool) if self.end_site is None
               else np.asarray(self.end_site, dtype=bool).reshape(n))
        if len(set(self.names)) != n:
            dup = sorted({x for x in self.names if self.names.count(x) > 1})
            raise ValueError(f"duplicate joint names: {', '.join(dup)}")
        if parents.shape != (n,) or np.any(parents >= np.arange(n)):
            raise ValueError("parents must be a (J,) array with parent index < child index")
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "rest_rotations", rest)
        object.__setattr__(self, "end_site", end)
        object.__setattr__(self, "_index", {name: i for i, name in enumerate(self.names)})
        depth = np.zeros(n, dtype=int)
        for j, p in enumerate(parents):
            depth[j] = 0 if p < 0 else depth[p] + 1
        # joints grouped by depth: FK runs one batched step per level, not per joint (a stable sort: linear
        # in the joint count however deep the tree, each level in joint order)
        order = np.argsort(depth, kind="stable")
        cuts = np.flatnonzero(np.diff(depth[order])) + 1
        object.__setattr__(self, "_levels", tuple(np.split(order, cuts)) if n else ())

    def __len__(self) -> int:
        return len(self.names)

    def turned(self, turn: np.ndarray) -> Skeleton:
        """This skeleton in a world turned by ``turn`` (3, 3), a rotation: each root's rest offset and
        rotation turned. A pose of it, the same joint rotations and translations but the roots'
        translations turned (``turn @ t``), is this skeleton's pose turned."""
        roots = self.parents < 0
        offsets, rest = self.offsets.copy(), self.rest_rotations.copy()
        offsets[roots] = offsets[roots] @ turn.T
        rest[roots] = turn @ rest[roots]
        return Skeleton(self.names, self.parents, offsets, rest, self.end_site)

    def index(self, name: str) -> int:
        """Index of joint ``name``; KeyError naming the joint if absent."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"no joint named {name!r} in the skeleton") from None

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def ancestors(self, j: int) -> list[int]:
        """Indices from ``j``'s parent up to the root."""
        out = []
        p = self.parents[j]
        while p >= 0:
            out.append(int(p))
            p = self.parents[p]
        return out

    def is_ancestor(self, a: int, j: int) -> bool:
        """True if ``a`` is a strict ancestor of ``j``."""
        return a in self.ancestors(j)

    def path(self, a: int, j: int) -> list[int]:
        """Joints strictly between ancestor ``a`` and ``j``, top-down."""
        chain = []
        p = self.parents[j]
        while p != a:
            if p < 0:
                raise ValueError(f"{self.names[a]} is not an ancestor of {self.names[j]}")
            chain.append(int(p))
            p = self.parents[p]
        return chain[::-1]

    def subset(self, joints) -> Skeleton:
        """The sub-tree of ``joints`` (indices, sorted, closed under parents): the same rest pose, so
        FK of its joints gives their positions and rotations in the whole skeleton."""
        joints = np.asarray(joints, int)
        new = {int(j): i for i, j in enumerate(joints)}
        parents = [new[int(p)] if p >= 0 else -1 for p in self.parents[joints]]
        return Skeleton(tuple(self.names[j] for j in joints), np.array(parents, int), self.offsets[joints],
                        self.rest_rotations[joints], self.end_site[joints])

    def rest_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (J, 3, 3) and positions (J, 3) of the rest pose."""
        rot, pos = forward_kinematics(self, identity_rotations(1, len(self)))
        return rot[0], pos[0]


@dataclass
class Motion:
    """A sequence of poses on a skeleton.

    Attributes:
        skeleton: the skeleton.
        rotations: (N, J, 3, 3) pose rotation of each joint (after its rest rotation).
        translations: (N, J, 3) pose translation of each joint, in its parent's
            frame, added to the offset (file units; zero for most joints).
        frame_time: seconds per frame.
    """

    skeleton: Skeleton
    rotations: np.ndarray
    translations: np.ndarray
    frame_time: float

    def __len__(self) -> int:
        return self.rotations.shape[0]

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (N, J, 3, 3) and positions (N, J, 3) of every frame."""
        return forward_kinematics(self.skeleton, self.rotations, self.translations)


def identity_rotations(n: int, j: int) -> np.ndarray:
    """(n, j, 3, 3) identity rotations."""
    return np.broadcast_to(np.eye(3), (n, j, 3, 3)).copy()


def forward_kinematics(skeleton: Skeleton, rotations: np.ndarray,
                       translations: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Batched forward kinematics.

    Args:
        skeleton: the joint tree.
        rotations: (N, J, 3, 3) pose rotations.
        translations: (N, J, 3) pose translations (file units) or None for zero.

    Returns:
        world rotations (N, J, 3, 3) and world positions (N, J, 3), file units.
    """
    rotations = np.asarray(rotations, dtype=float)
    n, nj = rotations.shape[:2]
    local_r = np.einsum("jab,njbc->njac", skeleton.rest_rotations, rotations)
    local_t = np.repeat(skeleton.offsets[None], n, axis=0)
    if translations is not None:
        local_t += translations
    world_r = np.empty_like(local_r)
    world_p = np.empty((n, nj, 3))
    roots = skeleton._levels[0]
    world_r[:, roots] = local_r[:, roots]
    world_p[:, roots] = local_t[:, roots]
    for level in skeleton._levels[1:]:
        if len(level) == 1:  # a chain: plain indices (views) cost a fraction of fancy indexing
            j = int(level[0])
            p = int(skeleton.parents[j])
            world_r[:, j] = world_r[:, p] @ local_r[:, j]
            world_p[:, j] = world_p[:, p] + (world_r[:, p] @ local_t[:, j, :, None])[..., 0]
            continue
        parent_r = world_r[:, skeleton.parents[level]]
        world_r[:, level] = parent_r @ local_r[:, level]
        world_p[:, level] = world_p[:, skeleton.parents[level]] + (parent_r @ local_t[:, level, :, None])[..., 0]
    return world_r, world_p
