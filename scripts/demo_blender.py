"""The main job, headless: DataPose on Rigify's human metarig, from hand/foot targets to a baked action.

    blender -b --python scripts/demo_blender.py -- --out out/demo     # with a Blender executable
    python scripts/demo_blender.py --out out/demo                     # with the bpy module (.venv)
    python scripts/demo_blender.py --out out/rigify --rig rigify      # on the Rigify-generated rig

What it does, as an animator would in the UI:

1. builds Rigify's human metarig (a real rig) and registers DataPose from this
   checkout (the repository root imported as package ``datapose``); with
   ``--rig rigify``, generates Rigify's control rig from it (face removed: it
   has nothing to do with hands and feet and takes most of the generate time)
   and works on that, so the bake lands on the FK controls with the IK/FK
   switches keyed to FK;
2. imports the CMU lifting clip 115_02 as the reference
   (``bpy.ops.datapose.import_reference``);
3. puts scene markers at the 7 keyframes and creates the four target empties
   (``bpy.ops.datapose.setup_targets``), then moves them to the wrists and ankles
   of the development clip 115_10 at frames 0, 11, 21, 36, 48, 63, 84, scaled to
   the rig (metarig leg length / CMU leg length), turned to face the rig's way
   and moved so the clip starts at the rig's feet, and keys them;
4. fills the reference frames (``suggest_reference_frames``) and runs
   ``bpy.ops.datapose.generate()``;
5. writes ``OUT/demo.blend``, Workbench previews ``OUT/keyframe_FF.png`` of
   each keyframe (FF = frame; 320x240, side view; a skinned edge mesh stands in
   for the bones, red spheres for the targets) and ``OUT/report.json`` /
   ``OUT/report.txt``: per keyframe the effector errors measured in Blender
   (the evaluated heads of the bones that deform the mesh, e.g. ``DEF-hand.L``
   on the generated rig, vs. the empties, world space, mm), balance, and timings.

Exit status 0 on success, 2 with a one-line message on a user error (data missing).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "cmu"
REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
TARGETS_CLIP = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
KEYFRAMES = (0, 11, 21, 36, 48, 63, 84)
EFFECTORS = ("left_hand", "right_hand", "left_foot", "right_foot")
RESOLUTION = (320, 240)
RIGS = ("metarig", "rigify")
#: bone subtrees without stand-ins (the face rig would only clutter the previews)
SKIP_SUBTREES = ("face", "breast.L", "breast.R")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(prog="demo_blender.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--data", type=Path, default=DATA, help=f"CMU BVH folder (default {DATA})")
    parser.add_argument("--rig", choices=RIGS, default="metarig",
                        help="metarig (Rigify's human metarig) or rigify (the control rig generated from it)")
    parser.add_argument("--no-render", action="store_true", help="skip the PNG previews")
    return parser.parse_args(argv)


def import_datapose():
    """The checkout as package ``datapose`` (what Blender names ``bl_ext.<repo>.datapose``)."""
    if "datapose" in sys.modules:
        return sys.modules["datapose"]
    spec = importlib.util.spec_from_file_location("datapose", REPO / "__init__.py",
                                                  submodule_search_locations=[str(REPO)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["datapose"] = module
    spec.loader.exec_module(module)
    return module


class Timer:
    def __init__(self):
        self.times: dict[str, float] = {}
        self._start = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = round(now - self._start, 3)
        self._start = now


# --- targets from the development clip --------------------------------------------------------

def _basis(np, left):
    """Columns (left, up, forward) of a body-facing frame from a hip line (core: Y up, Z forward)."""
    up = np.array([0.0, 1.0, 0.0])
    left = np.array(left, dtype=float)
    left[1] = 0.0
    left /= np.linalg.norm(left)
    return np.column_stack([left, up, np.cross(left, up)])


def cmu_targets(rig, rig_model, data: Path) -> dict[str, dict[int, list[float]]]:
    """effector -> frame -> Blender world position (Z up) of 115_10's wrists/ankles placed on the rig."""
    import numpy as np

    from datapose.blender_addon.armature import core_to_world
    from datapose.core.bvh import read_bvh
    from datapose.core.cli import character_model

    clip = read_bvh(data / TARGETS_CLIP)
    cmu, _ = character_model(clip)
    _, wp = clip.to_motion().world()  # (N, J, 3) CMU units, Y up
    rig_pos = rig_model.rest_world_pos
    scale = rig_model.leg_length / cmu.leg_length

    def hips(model, pos):
        return pos[model.joint["left_thigh"]] - pos[model.joint["right_thigh"]]

    def feet(model, pos):
        return 0.5 * (pos[model.joint["left_foot"]] + pos[model.joint["right_foot"]])

    first = wp[KEYFRAMES[0]]
    turn = _basis(np, hips(rig_model, rig_pos)) @ _basis(np, hips(cmu, first)).T
    origin_cmu, origin_rig = feet(cmu, first), feet(rig_model, rig_pos)
    to_world = core_to_world(rig)
    out: dict[str, dict[int, list[float]]] = {}
    for e in EFFECTORS:
        out[e] = {}
        for f in KEYFRAMES:
            p_core = origin_rig + scale * turn @ (wp[f, cmu.joint[e]] - origin_cmu)
            out[e][f] = (to_world[:3, :3] @ p_core + to_world[:3, 3]).tolist()
    return out


# --- scene --------------------------------------------------------------------------------------

def build_rig(bpy, kind: str):
    """Rigify's human metarig, or (``kind`` "rigify") the control rig generated from it, active."""
    import addon_utils

    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    rig = bpy.context.object
    assert rig.type == 'ARMATURE'
    if kind == "metarig":
        return rig
    bpy.ops.object.mode_set(mode='EDIT')
    bones = rig.data.edit_bones
    for b in [bones["face"], *bones["face"].children_recursive]:
        bones.remove(b)
    bpy.ops.object.mode_set(mode='OBJECT')
    before = set(bpy.data.objects)
    if bpy.ops.pose.rigify_generate() != {'FINISHED'}:
        raise RuntimeError("Rigify could not generate the control rig from the metarig")
    generated = next(o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE')
    rig.hide_set(True)
    rig.hide_render = True
    activate(bpy, generated)
    return generated


def activate(bpy, ob) -> None:
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob


def rig_model(rig):
    from datapose.blender_addon.armature import skeleton_from_armature
    from datapose.core.mapping import resolve_mapping
    from datapose.core.model import BodyModel

    sk = skeleton_from_armature(rig)
    mapping = resolve_mapping(sk)
    return BodyModel(sk, mapping), mapping


def target_empties(bpy, rig) -> dict:
    names = {e: f"{rig.name}_{e}" for e in EFFECTORS}
    return {e: bpy.data.objects.get(n) for e, n in names.items()}


def place_targets(bpy, rig, targets: dict[str, dict[int, list[float]]]) -> dict:
    """Key each target empty (made by setup_targets) at its positions."""
    from mathutils import Matrix, Vector

    scene = bpy.context.scene
    empties = target_empties(bpy, rig)
    missing = [e for e, ob in empties.items() if ob is None]
    if missing:
        raise RuntimeError(f"setup_targets made no empty for {', '.join(missing)}")
    for f in KEYFRAMES:
        scene.frame_set(f)
        for e, ob in empties.items():
            ob.matrix_world = Matrix.Translation(Vector(targets[e][f]))
            bpy.context.view_layer.update()
            ob.keyframe_insert("location", frame=f)
    scene.frame_set(KEYFRAMES[0])
    return empties


def _standin_radius(rig, bone) -> float:
    """Skin radius (m) of ``bone``'s stand-in: by its metarig name (Rigify's ``DEF-`` prefix and twist
    segments' ``.001`` dropped) and the length of the whole limb bone."""
    name = bone.name.removeprefix("DEF-")
    whole = rig.data.bones.get(f"ORG-{name.rsplit('.', 1)[0]}") if name.endswith(".001") else None
    name = whole.name.removeprefix("ORG-") if whole else name
    if name == "spine.006":
        return 0.085  # head
    if name in ("spine", "spine.001", "spine.002", "spine.003"):
        return 0.07   # trunk
    if name.startswith("spine"):
        return 0.035  # neck
    return min(max(0.12 * (whole or bone).length, 0.008), 0.045)


def bone_standin(bpy, rig):
    """A mesh with one edge per deforming bone (a bone's head shares its parent's tail vertex where they
    meet), each vertex weighted to its bone; Armature then Skin modifiers turn it into limbs that follow
    the pose (armatures themselves do not render). On a generated rig these are the ``DEF-`` bones, so the
    previews show what the rig deforms."""
    generated = any(b.name.startswith("DEF-") for b in rig.data.bones)
    bones = [b for b in rig.data.bones
             if (b.use_deform or not generated)
             and not any(a.name.removeprefix("DEF-") in SKIP_SUBTREES for a in (b, *b.parent_recursive))]
    verts, edges, owner, radius, tail_vertex = [], [], [], [], {}
    for b in bones:  # parents come before children in rig.data.bones
        parent_tail = tail_vertex.get(b.parent.name) if b.parent else None
        if parent_tail is not None and (verts[parent_tail] - b.head_local).length < 1e-4:
            head = parent_tail
        else:
            head = len(verts)
            verts.append(b.head_local.copy())
            owner.append(b.name)
            radius.append(_standin_radius(rig, b))
        tail_vertex[b.name] = len(verts)
        verts.append(b.tail_local.copy())
        owner.append(b.name)
        radius.append(_standin_radius(rig, b))
        edges.append((head, tail_vertex[b.name]))
    mesh = bpy.data.meshes.new(f"{rig.name}_standin")
    mesh.from_pydata([tuple(v) for v in verts], edges, [])
    ob = bpy.data.objects.new(f"{rig.name}_standin", mesh)
    bpy.context.scene.collection.objects.link(ob)
    ob.parent = rig
    for name in dict.fromkeys(owner):
        ob.vertex_groups.new(name=name)
    for i, name in enumerate(owner):
        ob.vertex_groups[name].add([i], 1.0, 'REPLACE')
    ob.modifiers.new("Armature", 'ARMATURE').object = rig
    ob.modifiers.new("Skin", 'SKIN')
    sub = ob.modifiers.new("Subdivision", 'SUBSURF')
    sub.levels = sub.render_levels = 1
    skin = mesh.skin_vertices[0].data
    # one root per connected piece (the Skin modifier collapses pieces without one)
    piece = list(range(len(verts)))

    def find(i):
        while piece[i] != i:
            piece[i] = piece[piece[i]]
            i = piece[i]
        return i

    for a, b in edges:
        piece[find(a)] = find(b)
    rooted = set()
    for i, r in enumerate(radius):
        skin[i].radius = (r, r)
        root = find(i)
        skin[i].use_root = root not in rooted
        rooted.add(root)
    ob.color = (0.35, 0.5, 0.8, 1.0)
    return ob


def target_spheres(bpy, empties: dict) -> list:
    out = []
    for e, empty in empties.items():
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.03, segments=16, ring_count=8)
        sphere = bpy.context.object
        sphere.name = f"{empty.name}_marker"
        sphere.parent = empty
        sphere.matrix_parent_inverse.identity()
        sphere.location = (0.0, 0.0, 0.0)
        sphere.color = (0.9, 0.15, 0.1, 1.0) if e.endswith("hand") else (0.95, 0.6, 0.05, 1.0)
        out.append(sphere)
    return out


def setup_render(bpy, points) -> None:
    """Workbench, 320x240, an orthographic camera on the character's left (+X) framing ``points``."""
    import numpy as np

    scene = bpy.context.scene
    centre_xy = np.mean(np.asarray(points), axis=0)
    bpy.ops.mesh.primitive_plane_add(size=3.0, location=(float(centre_xy[0]), float(centre_xy[1]), 0.0))
    floor = bpy.context.object
    floor.name = "floor"
    floor.color = (1.0, 1.0, 1.0, 1.0)

    # Looking from the character's left (+X), turned 25 degrees towards its front (-Y), 10 degrees down.
    azimuth, elevation = math.radians(25.0), math.radians(10.0)
    back = np.array([math.cos(elevation) * math.cos(azimuth), -math.cos(elevation) * math.sin(azimuth),
                     math.sin(elevation)])  # from the subject towards the camera
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    pts = np.asarray(points)
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    rel = pts - centre
    width, height = np.ptp(rel @ right), np.ptp(rel @ up)
    centre = centre + right * 0.5 * ((rel @ right).max() + (rel @ right).min()) \
        + up * 0.5 * ((rel @ up).max() + (rel @ up).min())
    cam_data = bpy.data.cameras.new("preview")
    cam_data.type = 'ORTHO'
    cam_data.ortho_scale = 1.2 * max(width, height * RESOLUTION[0] / RESOLUTION[1])
    cam = bpy.data.objects.new("preview", cam_data)
    scene.collection.objects.link(cam)
    from mathutils import Matrix

    rot = Matrix(np.column_stack([right, up, back]).tolist())  # camera looks along its -Z
    cam.matrix_world = Matrix.Translation(centre + 8.0 * back) @ rot.to_4x4()
    scene.camera = cam

    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.render.resolution_x, scene.render.resolution_y = RESOLUTION
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = 'PNG'
    shading = scene.display.shading
    shading.light = 'STUDIO'
    shading.color_type = 'OBJECT'
    shading.show_shadows = True
    scene.render.use_stamp = True
    scene.render.use_stamp_date = scene.render.use_stamp_time = scene.render.use_stamp_render_time = False
    scene.render.use_stamp_camera = scene.render.use_stamp_lens = scene.render.use_stamp_scene = False
    scene.render.use_stamp_filename = scene.render.use_stamp_memory = False
    scene.render.use_stamp_frame = True
    scene.render.stamp_font_size = 10


def render_keyframes(bpy, out: Path) -> list[str]:
    scene = bpy.context.scene
    files = []
    for f in KEYFRAMES:
        scene.frame_set(f)
        path = out / f"keyframe_{f:02d}.png"
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        files.append(path.name)
    return files


# --- measurements -------------------------------------------------------------------------------

def measure(bpy, rig, mapping: dict, empties: dict) -> list[dict]:
    """Per keyframe: distance (mm) between the evaluated head of the bone that deforms each effector
    (``controls.deforming_bone``) and its empty, in world space."""
    from mathutils import Vector

    from datapose.blender_addon.controls import deforming_bone, measured_heads

    scene, view_layer = bpy.context.scene, bpy.context.view_layer
    bones = {e: deforming_bone(rig, mapping[e]) for e in empties}
    rows = []
    for f in KEYFRAMES:
        scene.frame_set(f)
        heads = measured_heads(view_layer.depsgraph, rig, set(bones.values()))
        errors = {e: round((Vector(heads[bones[e]]) - empty.matrix_world.translation).length * 1000.0, 4)
                  for e, empty in empties.items()}
        rows.append({"frame": f, "effector_error_mm": errors})
    return rows, bones


def addon_summary(rig) -> dict:
    """What Generate stored on the armature (per keyframe: reference frame, error, balance)."""
    props = getattr(rig, "datapose", None)
    if props is None:
        return {}
    keys = [{"frame": k.frame, "reference_frame": k.reference_frame,
             "error_mm": round(getattr(k, "error_mm", float("nan")), 4),
             "balance_inside": bool(getattr(k, "balance_inside", False)),
             "out_of_reach": getattr(k, "out_of_reach", "")} for k in props.keyframes]
    action = getattr(props, "result_action", None)
    return {"keyframes": keys, "status": getattr(props, "status", ""),
            "max_error_mm": getattr(props, "max_error_mm", None),
            "last_time_ms": getattr(props, "last_time_ms", None),
            "result_action": action.name if action else None,
            "reference": props.reference.name if getattr(props, "reference", None) else None}


def write_report(out: Path, report: dict) -> None:
    (out / "report.json").write_text(json.dumps(report, indent=2))
    lines = [f"DataPose demo: {report['rig']} <- targets {TARGETS_CLIP}, reference {REFERENCE}",
             f"generated action: {report['addon'].get('result_action')}; status: {report['addon'].get('status')}",
             "", f"{'frame':>5} {'ref':>5} {'L hand':>8} {'R hand':>8} {'L foot':>8} {'R foot':>8}  balance",
             ]
    by_frame = {k["frame"]: k for k in report["addon"].get("keyframes", [])}
    for row in report["keyframes"]:
        k = by_frame.get(row["frame"], {})
        errs = " ".join(f"{row['effector_error_mm'][e]:8.3f}" for e in EFFECTORS)
        bal = "inside" if k.get("balance_inside") else ("outside" if k else "?")
        lines.append(f"{row['frame']:5d} {k.get('reference_frame', '-')!s:>5} {errs}  {bal}")
    lines += ["", f"max effector error (Blender, world space): {report['max_effector_error_mm']:.3f} mm",
              "timings (s): " + ", ".join(f"{k} {v:.2f}" for k, v in report["timings"].items())]
    (out / "report.txt").write_text("\n".join(lines) + "\n")


# --- main ---------------------------------------------------------------------------------------

def run(args: argparse.Namespace) -> dict:
    import bpy

    timer = Timer()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    datapose = import_datapose()
    datapose.register()
    try:
        scene = bpy.context.scene
        scene.render.fps = 30
        scene.frame_start, scene.frame_end = KEYFRAMES[0], KEYFRAMES[-1]
        rig = build_rig(bpy, args.rig)
        model, mapping = rig_model(rig)
        timer.lap("rig")

        activate(bpy, rig)
        ops = bpy.ops.datapose
        ops.auto_map()
        ops.import_reference(filepath=str(args.data / REFERENCE))
        activate(bpy, rig)
        timer.lap("import_reference")

        for i, f in enumerate(KEYFRAMES):
            scene.timeline_markers.new(f"K{i}", frame=f)
        ops.setup_targets()
        empties = place_targets(bpy, rig, cmu_targets(rig, model, args.data))
        activate(bpy, rig)
        ops.suggest_reference_frames()
        timer.lap("targets")

        result = ops.generate()
        if result != {'FINISHED'}:
            raise RuntimeError(f"datapose.generate returned {result}: {addon_summary(rig).get('status')}")
        timer.lap("generate")

        rows, measured_bones = measure(bpy, rig, mapping, empties)
        timer.lap("measure")

        files = []
        if not args.no_render:
            bone_standin(bpy, rig)
            target_spheres(bpy, empties)
            points = [p for e in empties.values() for p in _fcurve_positions(e)]
            points += [tuple(rig.matrix_world @ b.head_local) for b in rig.data.bones if b.use_deform]
            setup_render(bpy, points)
            files = render_keyframes(bpy, out)
            timer.lap("render")

        activate(bpy, rig)
        scene.frame_set(KEYFRAMES[0])
        bpy.ops.wm.save_as_mainfile(filepath=str(out / "demo.blend"))
        timer.lap("save")

        report = {
            "rig": rig.name, "rig_kind": args.rig, "targets_clip": TARGETS_CLIP, "reference_clip": REFERENCE,
            "measured_bones": measured_bones, "keyframes": rows,
            "max_effector_error_mm": max(v for r in rows for v in r["effector_error_mm"].values()),
            "addon": addon_summary(rig),
            "previews": files, "blend": "demo.blend",
            "timings": {**timer.times, "total": round(sum(timer.times.values()), 3)},
        }
        write_report(out, report)
        return report
    finally:
        datapose.unregister()


def _fcurve_positions(ob) -> list[tuple]:
    """Keyed world positions of an (unparented) empty."""
    adt = ob.animation_data
    if adt is None or adt.action is None:
        return [tuple(ob.matrix_world.translation)]
    import bpy

    scene = bpy.context.scene
    pts = []
    for f in KEYFRAMES:
        scene.frame_set(f)
        pts.append(tuple(ob.matrix_world.translation))
    return pts


def main() -> int:
    args = parse_args()
    if not (args.data / REFERENCE).is_file() or not (args.data / TARGETS_CLIP).is_file():
        print(f"demo_blender: error: the CMU clips {REFERENCE} and {TARGETS_CLIP} are not in {args.data} "
              "(../shared/data/cmu beside the checkout, or --data)", file=sys.stderr)
        return 2
    if "bpy" not in sys.modules and not os.environ.get("BLENDER_USER_RESOURCES"):
        # bpy module: keep Blender's user config out of ~/.config/blender
        os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="datapose-blender-")
    report = run(args)
    print((args.out / "report.txt").read_text(), end="")
    print(f"demo_blender: wrote {args.out}/demo.blend, {len(report['previews'])} previews, report.json "
          f"in {report['timings']['total']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
