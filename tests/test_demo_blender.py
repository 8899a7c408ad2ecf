"""The headless main job ``scripts/demo_blender.py`` (real bpy, in its own process like the README runs it)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "demo_blender.py"
FRAMES = [0, 11, 21, 36, 48, 63, 84]
EFFECTORS = {"left_hand", "right_hand", "left_foot", "right_foot"}


def png_rows(path: Path) -> tuple[int, int, list[bytes]]:
    """Width, height and raw scanlines of an 8-bit RGB/RGBA PNG (stdlib only)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,), kind = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, colour = header[:4]
    assert depth == 8 and colour in (2, 6), header
    stride = width * (3 if colour == 2 else 4) + 1
    raw = zlib.decompress(idat)
    assert len(raw) == stride * height
    return width, height, [raw[i * stride:(i + 1) * stride] for i in range(height)]


@pytest.fixture(scope="module")
def demo(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--data", str(shared_data)],
                          check=False, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc


def test_report_meets_every_target(demo):
    out, proc = demo
    report = json.loads((out / "report.json").read_text())
    assert [k["frame"] for k in report["keyframes"]] == FRAMES
    for row in report["keyframes"]:
        assert set(row["effector_error_mm"]) == EFFECTORS
        assert max(row["effector_error_mm"].values()) < 1.0, row
    assert report["max_effector_error_mm"] < 1.0
    addon = report["addon"]
    assert addon["result_action"] == "metarig_DataPose"
    assert [k["frame"] for k in addon["keyframes"]] == FRAMES
    assert all(isinstance(k["balance_inside"], bool) for k in addon["keyframes"])
    assert report["timings"]["total"] < 60
    text = (out / "report.txt").read_text()
    assert "max effector error" in text and "metarig_DataPose" in text
    assert text in proc.stdout


def assert_previews(out: Path) -> None:
    """One 320x240 preview per keyframe, none blank."""
    names = sorted(p.name for p in out.glob("keyframe_*.png"))
    assert names == [f"keyframe_{f:02d}.png" for f in FRAMES]
    for name in names:
        width, height, rows = png_rows(out / name)
        assert (width, height) == (320, 240)
        assert len({row[1:] for row in rows}) > 40, f"{name} looks blank"


def test_previews_are_images_of_the_character(demo):
    assert_previews(demo[0])


def test_blend_reloads_with_the_generated_action(demo, bpy):
    out, _ = demo
    bpy.ops.wm.open_mainfile(filepath=str(out / "demo.blend"))
    rig = bpy.data.objects["metarig"]
    assert rig.type == 'ARMATURE'
    assert rig.animation_data.action.name == "metarig_DataPose"
    for effector in EFFECTORS:
        empty = bpy.data.objects[f"metarig_{effector}"]
        assert empty.type == 'EMPTY' and empty.animation_data.action is not None
    assert bpy.data.objects["metarig_standin"].type == 'MESH'
    assert bpy.context.scene.camera is not None
    assert any(ob.type == 'ARMATURE' and ob != rig for ob in bpy.data.objects)  # the reference


def test_arguments_after_double_dash(monkeypatch):
    """``blender -b --python demo_blender.py -- --out DIR`` passes Blender's own arguments first."""
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import demo_blender
    finally:
        sys.path.remove(str(SCRIPT.parent))
    monkeypatch.setattr(sys, "argv", ["blender", "-b", "--python", str(SCRIPT), "--", "--out", "x"])
    assert demo_blender.parse_args().out == Path("x")
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), "--out", "y", "--no-render"])
    args = demo_blender.parse_args()
    assert args.out == Path("y") and args.no_render


def test_missing_data_is_a_clear_error(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "o"), "--data", str(tmp_path)],
                          check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "not in" in proc.stderr and "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def rigify_demo(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("demo_rigify")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--data", str(shared_data),
                           "--rig", "rigify"], check=False, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def test_rigify_demo_meets_every_target_on_the_deforming_bones(rigify_demo):
    report = json.loads((rigify_demo / "report.json").read_text())
    assert report["rig_kind"] == "rigify"
    assert report["measured_bones"] == {"left_hand": "DEF-hand.L", "right_hand": "DEF-hand.R",
                                        "left_foot": "DEF-foot.L", "right_foot": "DEF-foot.R"}
    assert [k["frame"] for k in report["keyframes"]] == FRAMES
    for row in report["keyframes"]:
        assert max(row["effector_error_mm"].values()) < 1.0, row
    assert report["addon"]["result_action"] == f"{report['rig']}_DataPose"
    assert report["addon"]["max_error_mm"] < 1.0
    assert_previews(rigify_demo)


def test_rigify_demo_bakes_the_fk_controls(rigify_demo, bpy):
    """The saved file: the generated rig carries the baked action on its FK controls, switches keyed to FK."""
    bpy.ops.wm.open_mainfile(filepath=str(rigify_demo / "demo.blend"))
    report = json.loads((rigify_demo / "report.json").read_text())
    rig = bpy.data.objects[report["rig"]]
    action = rig.animation_data.action
    assert action.name == f"{rig.name}_DataPose"
    scene = bpy.context.scene
    for frame in (FRAMES[0], FRAMES[-1]):
        scene.frame_set(frame)
        for bone in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
            assert rig.pose.bones[bone]["IK_FK"] == pytest.approx(1.0), (bone, frame)
    still = [b for b in ("upper_arm_fk.L", "forearm_fk.R", "thigh_fk.L", "shin_fk.R", "torso")
             if _spread(rig, scene, b) < 1e-3]
    assert not still, f"controls not animated by the bake: {still}"


def _spread(rig, scene, bone) -> float:
    """How far the bone's baked rotation and location move over the keyframes (max deviation from the first)."""
    poses = []
    for frame in FRAMES:
        scene.frame_set(frame)
        pb = rig.pose.bones[bone]
        poses.append([*pb.rotation_quaternion, *pb.location])
    return max(max(abs(a - b) for a, b in zip(pose, poses[0])) for pose in poses)
