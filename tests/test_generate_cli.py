"""``python -m core generate``: the stable command-line contract."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from core.bvh import read_bvh
from core.cli import character_model
from core.targets import EFFECTORS

from .conftest import REPO
from .dev_problem import REFERENCE, TRUTH


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "core", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, check=False)


@pytest.fixture(scope="module")
def targets_json(shared_data, tmp_path_factory):
    clip = read_bvh(shared_data / TRUTH)
    model = character_model(clip)[0]
    _, pos = clip.to_motion().world()
    keys = [{"frame": f, "reference_frame": r,
             "targets": {e: {"position": pos[f, model.joint[e]].tolist()} for e in EFFECTORS}}
            for f, r in zip([0, 21, 48, 84], [0, 24, 56, 90], strict=True)]
    path = tmp_path_factory.mktemp("targets") / "targets.json"
    path.write_text(json.dumps({"keyframes": keys}))
    return path, keys


def generate(shared_data, tmp_path, targets, *extra):
    out, report = tmp_path / "out.bvh", tmp_path / "report.json"
    run = run_cli("generate", "--character", shared_data / TRUTH, "--reference", shared_data / REFERENCE,
                  "--targets", targets, "--out", out, "--report", report, *extra)
    return run, out, report


@pytest.mark.parametrize("extra", [(), ("--mu", "zero", "--sigma", "0.25"), ("--solver", "qlearning")])
def test_generate_writes_every_frame_and_a_report(shared_data, tmp_path, targets_json, extra):
    path, keys = targets_json
    run, out, report_path = generate(shared_data, tmp_path, path, *extra)
    assert run.returncode == 0, run.stderr
    clip, character = read_bvh(out), read_bvh(shared_data / TRUTH)
    assert len(clip.values) == keys[-1]["frame"] - keys[0]["frame"] + 1
    assert clip.skeleton.names == character.skeleton.names
    report = json.loads(report_path.read_text())
    assert len(report["keyframes"]) == len(keys)
    assert report["max_effector_error_mm"] < 1.0
    assert set(report["timings"]) >= {"retarget", "search", "refine", "total"}
    # keyframe rows of the BVH put the wrists on their targets (0.5 mm at the guessed real scale)
    model = character_model(clip)[0]
    _, pos = clip.to_motion().world()
    for key in keys:
        for e, t in key["targets"].items():
            err = ((pos[key["frame"], model.joint[e]] - t["position"]) ** 2).sum() ** 0.5
            assert err * report["metres_per_unit"] < 1e-3


@pytest.mark.parametrize("edit, message", [
    (lambda k: k[0]["targets"].update(nose={"position": [0, 0, 0]}), "unknown effector 'nose'"),
    (lambda k: k[1]["targets"]["left_hand"].update(position=[0, "x", 0]), "not a finite number"),
    (lambda k: k[2].update(reference_frame=5000), "out of range"),
    (lambda k: k.__delitem__(slice(1, None)), "at least 2 keyframes"),
])
def test_bad_targets_exit_with_one_line(shared_data, tmp_path, targets_json, edit, message):
    keys = json.loads(json.dumps(targets_json[1]))
    edit(keys)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"keyframes": keys}))
    run, out, _ = generate(shared_data, tmp_path, bad)
    assert run.returncode == 2 and message in run.stderr
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert not out.exists()


def test_unmappable_character_is_one_line(shared_data, tmp_path, targets_json):
    text = (shared_data / TRUTH).read_text().replace("LeftUpLeg", "Blob").replace("RightUpLeg", "Blub")
    char = tmp_path / "blob.bvh"
    char.write_text(text)
    run = run_cli("generate", "--character", char, "--reference", shared_data / REFERENCE, "--targets",
                  targets_json[0], "--out", tmp_path / "o.bvh", "--report", tmp_path / "r.json")
    assert run.returncode == 2 and "left_thigh" in run.stderr and "Traceback" not in run.stderr


@pytest.mark.parametrize("extra, message", [
    (("--unit", "-1"), "--unit must be positive"),
    (("--body-mass", "0", "--load", "10"), "--body-mass must be a positive mass"),
    (("--load", "-5"), "--load must be a mass"),
    (("--sigma", "wide"), "--sigma must be a positive number"),
])
def test_bad_options_exit_with_one_line(shared_data, tmp_path, targets_json, extra, message):
    run, out, _ = generate(shared_data, tmp_path, targets_json[0], *extra)
    assert run.returncode == 2 and message in run.stderr, run.stderr
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert not out.exists()
