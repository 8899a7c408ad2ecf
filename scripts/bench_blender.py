"""Regenerate in Blender (issue 10): 20 drags through the operator, timed, on the blocked metarig.

Real bpy (the ``bpy`` module), the rig and set-up of the drag soak
(``scripts/soak_drags.py``: Auto Map, Import Reference, Setup Targets,
Generate). Each drag moves one hand or foot empty by 5 cm at the next
keyframe in turn (every keyframe, every effector), then calls
``bpy.ops.datapose.regenerate()`` and times the call (the solve, the bake and
the measurement on the deforming bones, wall clock). A second pass of the
same drags runs under cProfile for the split by stage. Prints the times and
the split (``--profile``: the top functions too) and writes its section of
``results/bench.md``.

    python scripts/bench_blender.py [--drags 20] [--rig metarig|rigify] [--mesh] [--profile] [--no-write]

``--mesh``: a 32,514-vertex sphere skinned to the deform bones (an Armature modifier), as a
character's mesh would be; each configuration has its own lines in the file.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import cProfile
import json
import pstats
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

from soak_drags import EFFECTORS, blender_session, build, prepare

DRAG_M = 0.05
#: the skinned stand-in mesh of ``--mesh``: a UV sphere of these segments and rings (32,514 vertices)
MESH_SEGMENTS, MESH_RINGS = 256, 128
#: stage -> (file, function) whose cumulative time is the stage's, in a regenerate and in a live preview
STAGES = {"solve (core)": ("core/pipeline.py", "move_targets"), "bake": ("blender_addon/bake.py", "bake"),
          "measure": ("blender_addon/controls.py", "measure_keyframes"),
          "read targets": ("blender_addon/solver.py", "_read_keyed")}
PREVIEW_STAGES = {"polish (core refine)": ("core/pipeline.py", "_refine"), "bake": ("blender_addon/bake.py", "bake"),
                  "read targets": ("blender_addon/solver.py", "_read_keyed")}


def shares(stats: dict, stages: dict, total: float) -> dict[str, float]:
    """Each stage's cumulative time (cProfile stats) as a share of ``total`` seconds."""
    return {stage: sum(v[3] for k, v in stats.items() if k[0].endswith(path) and k[2] == function) / total
            for stage, (path, function) in stages.items()}


def profiled_previews(bpy, ob, n: int, operators) -> dict[str, float]:
    """``n`` more live previews (``drags(preview=True)``), only ``solver.preview`` under cProfile: the
    shares of ``PREVIEW_STAGES`` in it."""
    solver = sys.modules["datapose.blender_addon.solver"]
    original, profiler = solver.preview, cProfile.Profile()

    def preview(*args, **kwargs):
        profiler.enable()
        try:
            return original(*args, **kwargs)
        finally:
            profiler.disable()

    solver.preview = preview
    try:
        drags(bpy, ob, n, operators, preview=True)
    finally:
        solver.preview = original
    stats = pstats.Stats(profiler).stats
    total = sum(v[3] for k, v in stats.items() if k[0].endswith("blender_addon/solver.py") and k[2] == "preview")
    return shares(stats, PREVIEW_STAGES, total)


def drags(bpy, ob, n: int, operators, preview: bool = False) -> list[float]:
    """``n`` drags at the keyframes in turn; the operator's wall-clock seconds per drag. ``preview``:
    the seconds from the move to live mode's preview baked (the depsgraph update that notices it, then
    ``solver.preview``) instead, each followed by the (untimed) regenerate a pause brings."""
    solver = sys.modules["datapose.blender_addon.solver"]
    scene, props = bpy.context.scene, ob.datapose
    units = scene.unit_settings.scale_length
    frames = [k.frame for k in props.keyframes]
    times = []
    for i in range(n):
        f, e = frames[i % len(frames)], EFFECTORS[(i // len(frames)) % len(EFFECTORS)]
        scene.frame_set(f)
        empty = getattr(props, e)
        sign = 1.0 if (i // (len(frames) * len(EFFECTORS))) % 2 == 0 else -1.0
        if preview:
            start = time.perf_counter()
            empty.location = np.array(empty.matrix_world.translation) + [0.0, sign * DRAG_M / units, 0.0]
            bpy.context.view_layer.update()
            if solver.preview(bpy.context, ob) is None:
                raise SystemExit(f"drag {i}: no preview")
            times.append(time.perf_counter() - start)
            bpy.ops.datapose.regenerate()
            continue
        empty.location = np.array(empty.matrix_world.translation) + [0.0, sign * DRAG_M / units, 0.0]
        bpy.context.view_layer.update()
        operators.REPORTS.clear()
        start = time.perf_counter()
        result = bpy.ops.datapose.regenerate()
        times.append(time.perf_counter() - start)
        if result != {'FINISHED'}:
            raise SystemExit(f"drag {i}: regenerate {result}: {operators.REPORTS[-3:]}")
    return times


def skin_a_mesh(bpy, ob) -> None:
    """A UV sphere (``MESH_SEGMENTS`` x ``MESH_RINGS``) bound to ``ob``'s deform bones by an Armature
    modifier, its vertices dealt out to them in turn; ``ob`` stays active."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=MESH_SEGMENTS, ring_count=MESH_RINGS, radius=0.5, location=(0, 0, 1))
    mesh = bpy.context.object
    bones = [b.name for b in ob.data.bones if b.use_deform]
    n = len(mesh.data.vertices)
    for i, name in enumerate(bones):
        mesh.vertex_groups.new(name=name).add(list(range(i, n, len(bones))), 1.0, 'REPLACE')
    mesh.modifiers.new("Armature", 'ARMATURE').object = ob
    mesh.parent = ob
    bpy.context.view_layer.objects.active = ob


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drags", type=int, default=20)
    parser.add_argument("--rig", default="metarig", choices=["metarig", "rigify"])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "bench.md")
    parser.add_argument("--mesh", action="store_true", help="skin a 32,514-vertex mesh to the rig")
    parser.add_argument("--profile", action="store_true", help="print the top functions too")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--json", action="store_true", help="print the times as one JSON line last")
    args = parser.parse_args()
    with blender_session("datapose_bench_") as bpy:
        ob = build(bpy, args.rig)
        if args.mesh:
            skin_a_mesh(bpy, ob)
        operators = sys.modules["datapose.blender_addon.operators"]
        prepare(bpy, operators, ob, args.data)
        drags(bpy, ob, 2, operators)  # warm-up
        times = drags(bpy, ob, args.drags, operators)
        previews = drags(bpy, ob, args.drags, operators, preview=True)
        profiler = cProfile.Profile()  # a second, profiled pass for the split by stage
        profiler.enable()
        profiled = sum(drags(bpy, ob, args.drags, operators))
        profiler.disable()
        preview_split = profiled_previews(bpy, ob, args.drags, operators)
    stats = pstats.Stats(profiler)
    split = shares(stats.stats, STAGES, profiled)
    ms, preview_ms = np.array(times) * 1000, np.array(previews) * 1000
    rig = args.rig + (f" with a {MESH_SEGMENTS * (MESH_RINGS - 1) + 2:,}-vertex skinned mesh" if args.mesh else "")
    line = (f"| regenerate in Blender (operator call, bake and measurement included) | {rig}, "
            f"{args.drags} drags of {DRAG_M * 100:.0f} cm, every keyframe in turn | median {np.median(ms):.1f} ms, "
            f"max {ms.max():.1f} ms | profiled share: "
            + ", ".join(f"{s} {v * 100:.0f} %" for s, v in split.items()) + " |\n"
            f"| live preview (move → depsgraph update → `solver.preview` baked) | {rig}, the same drags | "
            f"median {np.median(preview_ms):.1f} ms, max {preview_ms.max():.1f} ms | the dragged keyframe "
            "polished onto its target, nothing re-learnt; the regenerate follows when the drag pauses; profiled "
            "share: " + ", ".join(f"{s} {v * 100:.0f} %" for s, v in preview_split.items()) + " |")
    print(line)
    if args.profile:
        stats.sort_stats(os.environ.get("SORT", "cumulative")).print_stats(30)
    if args.json:
        print(json.dumps({"median_ms": float(np.median(ms)), "max_ms": float(ms.max()), "drags": args.drags,
                          "preview_median_ms": float(np.median(preview_ms)), "preview_max_ms": float(preview_ms.max()),
                          "rig": args.rig, "split": split, "preview_split": preview_split}))
    if not args.no_write and args.out.exists():
        label = args.rig + ("+mesh" if args.mesh else "")
        begin, end = f"<!-- blender-bench:{label}:begin -->", f"<!-- blender-bench:{label}:end -->"
        text = args.out.read_text(encoding="utf-8")
        block = f"{begin}\n{line}\n{end}"
        if begin in text:
            text = text[:text.index(begin)] + block + text[text.index(end) + len(end):]
        else:
            text = text.rstrip("\n") + "\n\n" + block + "\n"
        args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
