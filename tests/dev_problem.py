"""The development problem shared by the search, hierarchy, pipeline and CLI tests.

Character and truth = CMU 115_10 (pick up a box), reference = 115_02 (same
subject, another take), 7 keyframes at the motion's phases with hand-picked
reference frames; targets = the truth's wrists and ankles. Loaded once per
test process.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.bvh import read_bvh
from core.cli import character_model
from core.model import BodyModel
from core.retarget import retarget
from core.targets import EFFECTORS, Keyframe, Target

TRUTH = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
TRUTH_FRAMES = [0, 11, 21, 36, 48, 63, 84]   # stand, reach down, lowest, lift, hold high, put back, stand
REF_FRAMES = [0, 12, 24, 40, 56, 72, 90]     # the same phases in 115_02
UNIT = 0.056444                              # metres per CMU unit


@dataclass(frozen=True)
class DevProblem:
    char: BodyModel              # the 115_10 skeleton's model
    qref: np.ndarray             # (N, D) 115_02 retargeted onto it
    truth_rot: np.ndarray        # (M, J, 3, 3) world rotations of 115_10
    truth_pos: np.ndarray        # (M, J, 3) world positions of 115_10

    def keys(self, with_reference: bool = True) -> list[Keyframe]:
        """Fresh keyframes with the truth's wrists and ankles as targets."""
        return [Keyframe(f, {e: Target(self.truth_pos[f, self.char.joint[e]].copy()) for e in EFFECTORS},
                         r if with_reference else None)
                for f, r in zip(TRUTH_FRAMES, REF_FRAMES, strict=True)]


@functools.cache
def load(data: Path) -> DevProblem:
    truth_clip, ref_clip = read_bvh(data / TRUTH), read_bvh(data / REFERENCE)
    char = character_model(truth_clip)[0]
    qref = retarget(ref_clip.to_motion(), character_model(ref_clip)[0], char).q
    rot, pos = truth_clip.to_motion().world()
    return DevProblem(char, qref, rot, pos)
