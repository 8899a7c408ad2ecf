"""Measure retargeting accuracy on the bundled clips and print a markdown table.

For each (source clip, character skeleton) pair: the angle between every
model link of the retargeted character and the matching source link, over
all frames and links (degrees; torso links over the segment both rigs span,
the pelvis as its hip line and the torso axis, see
``core.retarget.direction_errors``), the torso axis (pelvis joint to neck
base) on its own, the worst link by median and by 95th percentile, and the
time; then a second table of each link's 95th percentile (left/right: the
worse side). The last row uses real Blender (bpy) for Rigify's human metarig.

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
DANCE = "cmu_005_04_dance_arabesque_folding_arms_bending_back_ccbase_60fps.bvh"
BASKETBALL = "cmu_006_15_basketball_dribble_shoot_ccbase_60fps.bvh"
JUMP = "cmu_002_04_jump_balance_ccbase_60fps.bvh"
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
    (CMU, DANCE, "CMU -> CC base (dance file's rig)"),
    (CMU, BASKETBALL, "CMU -> CC base (basketball file's rig)"),
    (CMU, JUMP, "CMU -> CC base (jump file's rig)"),
    (DANCE, CMU, "CC base (dance, 600 fr) -> CMU"),
    (BASKETBALL, CMU, "CC base (basketball, 273 fr) -> CMU"),
    (JUMP, CMU, "CC base (jump, 241 fr) -> CMU"),
]
#: columns of the per-link table (left/right roles: the worse side)
LINK_COLUMNS = ("torso_axis", "hip_line", "spine", "chest", "neck", "head", "shoulder", "upper_arm", "forearm",
                "hand", "thigh", "shin", "foot", "toe")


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


def measure(label, source_clip, source, character) -> tuple[str, str]:
    """One row of each table for a pair."""
    start = time.perf_counter()
    result = retarget(source_clip.to_motion(), source, character)
    elapsed = time.perf_counter() - start
    s = result.error_summary()
    links = s["links"]
    by_median = max(links.items(), key=lambda kv: kv[1]["median"])
    by_p95 = max(links.items(), key=lambda kv: kv[1]["p95"])
    axis = links["torso_axis"]
    summary = (f"| {label} | {len(result.q)} | {s['all']['median']:.3f} | {s['all']['p95']:.3f} | "
               f"{s['all']['max']:.2f} | {axis['median']:.2f} / {axis['p95']:.2f} | "
               f"{by_median[0]} ({by_median[1]['median']:.2f}) | {by_p95[0]} ({by_p95[1]['p95']:.2f}) | {elapsed:.2f} |")
    cells = []
    for name in LINK_COLUMNS:
        values = [links[k]["p95"] for k in (name, f"left_{name}", f"right_{name}") if k in links]
        cells.append(f"{max(values):.2f}" if values else "–")
    return summary, f"| {label} | " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--no-blender", action="store_true", help="skip the rig that needs bpy")
    args = parser.parse_args()
    rows = []
    for source_name, character_name, label in PAIRS:
        source_clip, character_clip = read_bvh(args.data / source_name), read_bvh(args.data / character_name)
        source, character = character_model(source_clip)[0], character_model(character_clip)[0]
        rows.append(measure(label, source_clip, source, character))
    if not args.no_blender:
        import_checkout_as_datapose()
        from datapose.core.bvh import read_bvh as read
        from datapose.core.cli import character_model as model_of

        clip = read(args.data / CMU)
        rows.append(measure("CMU -> Rigify human metarig (Blender, Z-up, metres)", clip, model_of(clip)[0],
                            metarig_character()))
    print("| pair | frames | median° | p95° | max° | torso axis median / p95° | worst link (median°) "
          "| worst link (p95°) | time s |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(r[0] for r in rows))
    print()
    print("Per-link 95th percentile (degrees):")
    print()
    print("| pair | " + " | ".join(LINK_COLUMNS) + " |")
    print("|---|" + "---|" * len(LINK_COLUMNS))
    print("\n".join(r[1] for r in rows))


if __name__ == "__main__":
    main()
