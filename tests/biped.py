"""A CMU clip rebuilt in 3ds Max Biped's layout, for the tests of skeletons not bundled.

Biped's hierarchy: ``Bip01`` (the root motion) -> ``Bip01 Pelvis`` -> ``Bip01 Spine``,
and the thighs hang off ``Bip01 Spine``, beside ``Bip01 Spine1`` (not off the pelvis);
no hip joints between. Built from a CMU file: CMU's LowerBack (at the hips) becomes
``Bip01 Spine`` and carries the thighs, LHipJoint/RHipJoint are dropped, every joint
keeps its rest position and world rotation, so the performer's motion is CMU's but for
the hips, which now turn with the lower back as Biped's do. Names are written with
underscores (as a BVH reader and Blender's importer name them).
"""

from __future__ import annotations

import numpy as np

from core.bvh import BvhClip, motion_to_clip
from core.skeleton import Motion, Skeleton

_TRUNK = {"Hips": "Pelvis", "LowerBack": "Spine", "Spine": "Spine1", "Spine1": "Spine2"}
_LIMB = {"UpLeg": "Thigh", "Leg": "Calf", "ToeBase": "Toe0", "Shoulder": "Clavicle", "Arm": "UpperArm",
         "ForeArm": "Forearm", "FingerBase": "Finger2", "HandIndex1": "Finger1", "HandThumb": "Finger0"}


def _name(cmu: str) -> str:
    for side, letter in (("Left", "L"), ("Right", "R")):
        if cmu.startswith(side):
            base = cmu[len(side):]
            return f"Bip01_{letter}_{_LIMB.get(base, base)}"
    return "Bip01_" + _TRUNK.get(cmu, cmu)


def biped_clip(clip: BvhClip) -> BvhClip:
    """``clip`` (a CMU file) in Biped's layout, with a ``Bip01`` root carrying its translation."""
    sk, motion = clip.skeleton, clip.to_motion()
    world_rot, _ = motion.world()
    _, rest = sk.rest_pose()

    def parent(j: int) -> int:  # in the new tree, as a CMU index (-1: under Bip01)
        name = sk.names[j]
        p = sk.index("LowerBack") if name in ("LeftUpLeg", "RightUpLeg") else sk.parents[j]
        return sk.parents[p] if p >= 0 and sk.names[p] in ("LHipJoint", "RHipJoint") else p

    kept = [j for j, n in enumerate(sk.names) if n not in ("LHipJoint", "RHipJoint")]
    order = []  # depth first, so every parent comes before its children

    def visit(j: int) -> None:
        order.append(j)
        for c in sorted((c for c in kept if parent(c) == j), key=lambda c: (sk.names[c] == "Spine", c)):
            visit(c)

    visit(sk.index("Hips"))
    index = {j: k + 1 for k, j in enumerate(order)}  # 0 is Bip01
    names = ["Bip01"] + [f"{_name(sk.names[sk.parents[j]])}Nub" if sk.end_site[j] else _name(sk.names[j])
                         for j in order]
    parents = [-1] + [index.get(parent(j), 0) for j in order]
    offsets = [sk.offsets[0]] + [np.zeros(3) if parent(j) < 0 else rest[j] - rest[parent(j)] for j in order]
    biped = Skeleton(tuple(names), np.array(parents), np.array(offsets), end_site=[False, *sk.end_site[order]])
    n = len(motion)
    rotations = np.broadcast_to(np.eye(3), (n, len(names), 3, 3)).copy()
    translations = np.zeros((n, len(names), 3))
    translations[:, 0] = motion.translations[:, 0]
    for k, j in enumerate(order, start=1):
        p = parent(j)
        rotations[:, k] = world_rot[:, j] if p < 0 else np.swapaxes(world_rot[:, p], 1, 2) @ world_rot[:, j]
    channels = [clip.channels[0][:3]] + [clip.channels[j][-3:] if not sk.end_site[j] else () for j in order]
    return motion_to_clip(Motion(biped, rotations, translations, motion.frame_time), channels)
