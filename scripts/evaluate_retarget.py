"""Measure retargeting accuracy on the bundled clips and print a markdown table.

For each (source clip, character skeleton) pair: the angle between every
model link of the retargeted character and the matching source link, over
all frames and links (degrees), plus the worst link's median, and the time. The last row uses real Blender
(bpy) for Rigify's human metarig.

    python scripts/evaluate_retarget.py [--data ../shared/data/cmu]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.bvh import read_bvh
from core.cli import character_model
from core.retarget import retarget

CMU = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
PAIRS = [
    (CMU, CMU, "self, CMU 31-joint"),
    ("cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh", "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh",
     "self, CC base"),
    ("cmu_002_01_walk_ccbase_60fps.bvh", "cmu_002_01_walk_ccbase_60fps.bvh", "self, CC base + RL_BoneRoot (Z-up rest)"),
    (CMU, "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh", "CMU -> CC base"),
    (CMU, "cmu_002_01_walk_ccbase_60fps.bvh", "CMU -> CC base + RL_BoneRoot"),
    ("cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh", CMU, "CC base -> CMU"),
    ("cmu_001_08_playground_climb_sit_dangle_lower_to_ground_ccbase_60fps.bvh", CMU, "CC base (climb, 1305 fr) -> CMU"),
    ("cmu_115_06_pickup_box_bend_knees_30fps.bvh", "cmu_115_10_pickup_box_bend_waist_30fps.bvh", "CMU -> CMU (other take)"),
]


def metarig_character():
    """Rigify's human metarig from real Blender (bpy), as a core character model."""
    import bpy  # noqa: I001  (addon_utils exists only once bpy is imported)
    import addon_utils

    from datapose.blender_addon.armature import skeleton_from_armature
    from datapose.core.mapping import resolve_mapping
    from datapose.core.model import BodyModel

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    skeleton = skeleton_from_armature(bpy.context.object)
    return BodyModel(skeleton, resolve_mapping(skeleton))


def import_checkout_as_datapose() -> None:
    """Import the checkout as package ``datapose`` (the add-on reaches the core relatively)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("datapose", REPO / "__init__.py",
                                                  submodule_search_locations=[str(REPO)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["datapose"] = module
    spec.loader.exec_module(module)


def row(label, source_clip, source, character) -> str:
    start = time.perf_counter()
    result = retarget(source_clip.to_motion(), source, character)
    elapsed = time.perf_counter() - start
    s = result.error_summary()
    worst = max(s["links"].items(), key=lambda kv: kv[1]["median"])
    return (f"| {label} | {len(result.q)} | {s['all']['median']:.3f} | {s['all']['p95']:.3f} | "
            f"{s['all']['max']:.2f} | {worst[0]} ({worst[1]['median']:.2f}) | {elapsed:.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--no-blender", action="store_true", help="skip the rig that needs bpy")
    args = parser.parse_args()
    print("| pair | frames | median° | p95° | max° | worst link (median°) | time s |")
    print("|---|---|---|---|---|---|---|")
    for source_name, character_name, label in PAIRS:
        source_clip, character_clip = read_bvh(args.data / source_name), read_bvh(args.data / character_name)
        source, character = character_model(source_clip)[0], character_model(character_clip)[0]
        print(row(label, source_clip, source, character))
    if not args.no_blender:
        import_checkout_as_datapose()
        from datapose.core.bvh import read_bvh as read
        from datapose.core.cli import character_model as model_of

        clip = read(args.data / CMU)
        print(row("CMU -> Rigify human metarig (Blender, Z-up, metres)", clip, model_of(clip)[0], metarig_character()))

if __name__ == "__main__":
    main()
