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


def test_metarig_solver_fk_poses_under_a_sixth_of_the_joints(metarig):
    """The solver's FK (``forward(full=False)``) skips the metarig's face and fingers, and is exact."""
    skeleton = skeleton_from_armature(metarig)
    model = BodyModel(skeleton, resolve_mapping(skeleton))
    assert len(model.skeleton) == 198 and len(model._used_joints) < 198 / 6  # 159 bones and their leaf tails
    q = np.zeros((3, model.dof))
    q[:, :3] = model.rest_world_pos[model.joint["pelvis"]]
    q[:, 3:] = np.clip(np.random.default_rng(1).normal(0.0, 0.4, (3, model.dof - 3)), model.lower[3:],
                       model.upper[3:])
    (rot, pos), (sub_rot, sub_pos) = model.forward(q), model.forward(q, full=False)
    used = model._used_joints
    np.testing.assert_array_equal(sub_pos[:, used], pos[:, used])
    np.testing.assert_array_equal(sub_rot[:, used], rot[:, used])
