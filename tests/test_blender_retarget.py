"""Retargeting CMU mocap onto rigs that ship with Blender (real bpy)."""

from __future__ import annotations

import numpy as np
import pytest

from datapose.blender_addon.armature import skeleton_from_armature
from datapose.core.bvh import read_bvh
from datapose.core.mapping import resolve_mapping
from datapose.core.model import BodyModel
from datapose.core.retarget import retarget

CMU = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"


def test_cmu_onto_rigify_metarig(metarig, shared_data):
    """Z-up Blender rig in metres with its own rest pose: every link follows the mocap."""
    skeleton = skeleton_from_armature(metarig)
    mapping = resolve_mapping(skeleton)
    character = BodyModel(skeleton, mapping)
    clip = read_bvh(shared_data / CMU)
    source = BodyModel(clip.skeleton, resolve_mapping(clip.skeleton), translation_joint="Hips")
    result = retarget(clip.to_motion(), source, character)
    summary = result.error_summary()
    assert len(summary["links"]) >= 19
    for link, s in summary["links"].items():
        assert s["median"] < 1.0 and s["p95"] < 5.0, (link, s)
    # CMU units -> metres for a ~1 m leg: the hips stay about a leg length above the ground
    assert 0.03 < result.scale < 0.1
    _, pos = character.forward(result.q)
    hips = pos[:, [character.joint["left_thigh"], character.joint["right_thigh"]]].mean(1)
    assert np.median(hips[:, 1]) == pytest.approx(0.9, abs=0.25)
