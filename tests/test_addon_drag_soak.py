"""A short seeded drag soak in real bpy (issue 9, item 6; the long run is ``scripts/soak_drags.py``).

On Rigify's human metarig and on a Rigify-generated (FK) rig: Auto Map ->
Import Reference -> Setup Targets -> Generate, then random 0–20 cm drags of a
random target at a random keyframe, each followed by Regenerate
(``soak_drags.soak``). Every drag must finish (no exception, no refusal),
meet every target within 1 mm as measured in Blender on the deforming bones
(a target out of reach: within 1 mm of its closest reach) and equal a fresh
generate on the same targets within 1 mm on every joint.
"""

from __future__ import annotations

import pytest

from . import rigs
from .conftest import script_module

soak_drags = script_module("soak_drags")


def check(counts, drags: int) -> None:
    assert counts.drags == drags
    assert counts.exceptions == 0, counts.notes
    assert counts.false_refusals == 0, counts.notes
    assert counts.within_1mm == counts.successes == drags, counts.notes
    assert counts.equal_fresh == drags, counts.notes


@pytest.mark.slow
def test_drag_soak_on_the_metarig(bpy, addon, metarig, shared_data):
    rigs.metarig_blocking(bpy, metarig)
    counts = soak_drags.soak(bpy, metarig, 25, seed=1, data=shared_data, label="metarig")
    print(counts.summary())
    check(counts, 25)


@pytest.mark.slow
def test_drag_soak_on_a_rigify_generated_rig(bpy, addon, metarig, shared_data):
    rig = rigs.rigify_generated(bpy, metarig, ik=False)
    counts = soak_drags.soak(bpy, rig, 10, seed=2, data=shared_data, label="rigify")
    print(counts.summary())
    check(counts, 10)
