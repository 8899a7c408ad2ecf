"""The extension as users get it: ``scripts/build_extension.py`` builds the zips with scipy wheels,
and the linux-x64 zip installs into bpy 5.0.1 as a real extension and works (its operators
register; auto_map, setup_targets and generate run on Rigify's metarig).

The install runs in a fresh Python process with its own ``BLENDER_USER_RESOURCES`` and with the
venv's scipy hidden (Blender does not ship scipy), so the add-on can only get scipy from the wheel
bundled in the zip. Needs PyPI the first time (the wheels are cached in ``build/wheels``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
import build_extension

sys.path.remove(str(REPO / "scripts"))

# Runs in a subprocess: argv = zip, user-resources folder; prints one JSON line at the end.
INSTALL_CHECK = r"""
import importlib, importlib.abc, importlib.machinery, importlib.util, json, os, sys

zip_path, user = sys.argv[1], sys.argv[2]
os.environ["BLENDER_USER_RESOURCES"] = user

# Hide the venv's scipy and threadpoolctl: Blender has neither, the add-on must use the bundled wheels.
hidden = os.path.realpath(os.path.dirname(importlib.util.find_spec("scipy").submodule_search_locations[0]))

class HideVenvScipy(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name not in ("scipy", "threadpoolctl"):
            return None
        search = [p for p in sys.path if os.path.realpath(p or ".") != hidden]
        spec = importlib.machinery.PathFinder.find_spec(name, search)
        if spec is None:
            raise ModuleNotFoundError("No module named 'scipy' (venv copy hidden)", name=name)
        return spec

sys.meta_path.insert(0, HideVenvScipy())
for name in ("scipy", "threadpoolctl"):
    try:
        importlib.import_module(name)
        raise SystemExit(name + " importable before the install")
    except ModuleNotFoundError:
        pass

import bpy
import addon_utils
import numpy

out = {}
res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
out["install"] = sorted(res)
module = "bl_ext.user_default.datapose"
out["enabled"] = list(addon_utils.check(module))
import scipy
out["scipy_file"] = scipy.__file__
out["scipy_version"] = scipy.__version__
out["numpy_version"] = numpy.__version__
pkg = importlib.import_module(module)
out["package_file"] = pkg.__file__
pipeline = importlib.import_module(module + ".core.pipeline")
out["pipeline"] = pipeline.__name__
rotations = importlib.import_module(module + ".core.rotations")
out["rotations_scipy"] = rotations.Rotation.__module__
out["operators"] = sorted(dir(bpy.ops.datapose))
if "auto_map" in out["operators"]:
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    rig = bpy.context.object
    out["auto_map"] = sorted(bpy.ops.datapose.auto_map())
    props = getattr(rig, "datapose", None)
    out["has_props"] = props is not None
    # a small real run of the solver (scipy's least_squares and PCHIP, from the bundled wheel)
    scene = bpy.context.scene
    for f in (1, 12):
        scene.timeline_markers.new(f"K{f}", frame=f)
    out["setup_targets"] = sorted(bpy.ops.datapose.setup_targets())
    hand = props.left_hand
    scene.frame_set(12)
    hand.location.y -= 0.1
    hand.location.z += 0.1
    hand.keyframe_insert("location", frame=12)
    props.use_mu = False
    out["generate"] = sorted(bpy.ops.datapose.generate())
    out["status"] = props.status
    out["max_error_mm"] = props.max_error_mm
    out["action"] = rig.animation_data.action.name if rig.animation_data and rig.animation_data.action else None
    # the solver's BLAS threads: the preference (default 1), 0 = the library's own setting
    import threadpoolctl
    out["threadpoolctl_file"] = threadpoolctl.__file__
    blas = lambda: sorted({i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"})
    solver = importlib.import_module(module + ".blender_addon.solver")
    prefs = bpy.context.preferences.addons[module].preferences
    out["default_threads"] = prefs.solver_threads
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        out["threads"] = {}
        for setting in (1, 0):
            prefs.solver_threads = setting
            seen = []
            solver.generate(bpy.context, rig, progress=lambda i, text: seen.append(blas()))
            out["threads"][setting] = seen
        out["threads_after"] = blas()
addon_utils.disable(module, default_set=True)
print("RESULT " + json.dumps(out), flush=True)
# leave without interpreter teardown: bpy 4.2 as a module can crash there (EGL), after all the work is done
os._exit(0)
"""


def test_manifest_with_wheels_goes_before_the_first_table():
    text = 'id = "x"\n\n[permissions]\nfiles = "y"\n'
    got = build_extension.manifest_with_wheels(text, ["a.whl", "b.whl"], ["linux-x64"])
    head, _, tail = got.partition("[permissions]")
    assert 'platforms = ["linux-x64"]' in head
    assert '"./wheels/a.whl",' in head and '"./wheels/b.whl",' in head
    assert tail == '\nfiles = "y"\n'
    with pytest.raises(build_extension.BuildError):
        build_extension.manifest_with_wheels(got, ["a.whl"], ["linux-x64"])


def test_every_platform_and_python_has_a_pattern():
    for platform in ("windows-x64", "macos-arm64", "macos-x64", "linux-x64"):
        for python in ("3.11", "3.13"):
            pattern = build_extension.wheel_pattern(platform, python)
            assert pattern.startswith(f"scipy-{build_extension.SCIPY_VERSION}-cp3")


@pytest.mark.slow
def test_linux_zip_builds_installs_and_uses_its_scipy(tmp_path):
    out = tmp_path / "dist"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"), "--out", str(out),
                           "--platforms", "linux-x64", "--work", str(tmp_path / "work")],
                          check=False, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (zip_path,) = out.glob("datapose-*.zip")
    assert zip_path.name == "datapose-0.1.0-linux_x64.zip"

    names = zipfile.ZipFile(zip_path).namelist()
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    v = build_extension.SCIPY_VERSION
    scipy_wheels = [w for w in wheels if w.startswith("wheels/scipy-")]
    assert [w.split("-")[:3] for w in scipy_wheels] == [["wheels/scipy", v, "cp311"], ["wheels/scipy", v, "cp313"]]
    assert all("manylinux" in w for w in scipy_wheels)
    assert sorted(set(wheels) - set(scipy_wheels)) == [f"wheels/{name}-{version}-py3-none-any.whl"
                                                       for name, version in build_extension.PURE_WHEELS]
    assert {"blender_manifest.toml", "__init__.py", "core/pipeline.py", "blender_addon/__init__.py"} <= set(names)
    assert not any(n.startswith((".venv/", "tests/", "scripts/", ".ci/", ".git", "build/", "results/"))
                   or "__pycache__" in n for n in names)
    manifest = zipfile.ZipFile(zip_path).read("blender_manifest.toml").decode()
    assert 'platforms = ["linux-x64"]' in manifest.split("[build.generated]")[1]

    user = tmp_path / "user"
    user.mkdir()
    proc = subprocess.run([sys.executable, "-c", INSTALL_CHECK, str(zip_path), str(user)],
                          check=False, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = json.loads(lines[-1][len("RESULT "):])

    assert got["install"] == ["FINISHED"]
    assert got["enabled"] == [True, True]
    # scipy comes from the wheel Blender installed for the extension, inside the user resources
    scipy_file = Path(got["scipy_file"]).resolve()
    assert scipy_file.is_relative_to(user.resolve()), scipy_file
    assert "extensions" in scipy_file.parts and "site-packages" in scipy_file.parts
    assert got["scipy_version"] == v
    assert got["numpy_version"].startswith("1.26")  # what bpy 5.0.1 (and Blender 5.0) runs with
    assert Path(got["package_file"]).resolve().is_relative_to(user.resolve())
    assert got["pipeline"] == "bl_ext.user_default.datapose.core.pipeline"
    assert got["rotations_scipy"].startswith("scipy.spatial.transform")
    expected = {"auto_map", "import_reference", "setup_targets", "suggest_reference_frames",
                "generate", "regenerate", "next_candidate", "previous_candidate", "restore_action"}
    assert expected <= set(got["operators"])
    assert got["auto_map"] == ["FINISHED"]
    assert got["has_props"]
    assert got["setup_targets"] == ["FINISHED"]
    assert got["generate"] == ["FINISHED"], got["status"]
    assert got["max_error_mm"] < 1.0, got["status"]
    assert got["action"] == "metarig_DataPose"
    # the solver limits BLAS to the preference's threads (1 by default) with the bundled threadpoolctl,
    # leaves it alone at 0 and restores it afterwards
    assert Path(got["threadpoolctl_file"]).resolve().is_relative_to(user.resolve())
    assert got["default_threads"] == 1
    assert got["threads"]["1"] and all(n == [1] for n in got["threads"]["1"]), got["threads"]
    assert got["threads"]["0"] and all(n == [2] for n in got["threads"]["0"]), got["threads"]
    assert got["threads_after"] == [2]
