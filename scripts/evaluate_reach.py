"""Reach evaluation: every target a body can reach is met, on every bundled clip.

For each clip in ``../shared/data/cmu`` the clip's own skeleton is the
character and ``KEYS`` keyframes spread over the clip are drawn from its own
frames: the targets are its wrists and ankles there, so every target is
reachable by construction. The reference is another clip of the same subject
where one exists, otherwise a clip of the other rig (cross-rig). Variants:

* ``default``: μ and σ estimated, reference frames suggested;
* ``mu=0``: the paper's baseline (b), no reference at all;
* ``rot90`` / ``rot180``: targets turned about the vertical and moved
  (the result must be the default's, turned: ``turn mm`` is the largest
  joint-position difference after turning back);
* ``6ch``: the character and targets read from a rewrite of the clip with
  position channels on every joint (positions = OFFSET);
* ``upside-down``: targets turned half a turn about a horizontal axis (a
  handstand's layout: no upright placement reaches them), the reference
  upright as it is.

Per clip and variant: the share of keyframes with every target within 1 mm
in the file's real unit (measured by FK of the written keyframe poses), the
worst miss (mm), MPJPE against the clip (cm, the joints the model moves), the
copy-the-reference baseline's MPJPE (the reference pose placed on the
targets, limbs by two-bone IK, refined) and the generate time.

Writes ``results/reach.md`` and prints the table.

    python scripts/evaluate_reach.py [--data ../shared/data/cmu] [--out results] [--clips SUBSTR ...]
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy is imported

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np

from core import bvh
from core.cli import character_model
from core.hierarchy import LIMBS, SimplifiedBody
from core.pipeline import Generator, Options
from core.refine import refine
from core.retarget import retarget
from core.targets import EFFECTORS, Keyframe, Target

KEYS = 8                       # keyframes per clip, spread over it
TOLERANCE_MM = 1.0             # a reachable target must end this close (real units)
#: metres per file unit, from ../shared/data/README.md (the truth, not a guess)
CMU_UNIT, CC_UNIT = 0.056444, 0.01
#: clip -> reference clip (same subject where the data has one, else the other rig)
REFERENCES = {
    "cmu_115_02": "cmu_115_10", "cmu_115_10": "cmu_115_02", "cmu_115_06": "cmu_115_02",
    "cmu_002_01": "cmu_002_04", "cmu_002_04": "cmu_002_01",
    "cmu_001_08": "cmu_115_02", "cmu_003_01": "cmu_115_02", "cmu_005_04": "cmu_115_02",
    "cmu_006_15": "cmu_115_02", "cmu_007_01": "cmu_115_02",
}
TURN_SHIFT = np.array([1.3, 0.0, -0.7])   # leg lengths: where the turned variants are moved to
FLIP = np.diag([1.0, -1.0, -1.0])           # the upside-down variant: half a turn about the horizontal X


@dataclass
class Case:
    name: str
    model: object
    unit: float                 # metres per file unit
    truth_pos: np.ndarray       # (N, J, 3)
    frames: list
    qref: np.ndarray | None     # reference retargeted onto the model


def metres_per_unit(clip) -> float:
    return CC_UNIT if any(n.startswith(("CC_Base", "RL_")) for n in clip.skeleton.names) else CMU_UNIT


def keyframes(model, pos: np.ndarray, frames, turn: np.ndarray | None = None, shift=None) -> list[Keyframe]:
    out = []
    for f in frames:
        targets = {}
        for e in EFFECTORS:
            p = pos[f, model.joint[e]]
            if turn is not None:
                p = turn @ p + shift
            targets[e] = Target(p.copy())
        out.append(Keyframe(int(f), targets))
    return out


def yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def misses_mm(model, q: np.ndarray, keys, unit: float) -> np.ndarray:
    """(T, 4) effector distances (mm) of keyframe poses ``q`` from their targets."""
    _, pos = model.forward(q)
    return np.array([[np.linalg.norm(pos[t, model.joint[e]] - k.targets[e].position) * unit * 1000
                      for e in EFFECTORS] for t, k in enumerate(keys)])


def body_joints(model) -> np.ndarray:
    """(J,) the joints the model moves: the pelvis and below, End Sites left out (a root above the
    pelvis, such as the CC rigs' RL_BoneRoot, stays where the file has it)."""
    sk, pelvis = model.skeleton, model.joint["pelvis"]
    return np.array([(j == pelvis or sk.is_ancestor(pelvis, j)) and not sk.end_site[j] for j in range(len(sk))])


def mpjpe_cm(model, q: np.ndarray, truth: np.ndarray, unit: float, turn=None, shift=None) -> float:
    _, pos = model.forward(q)
    if turn is not None:
        pos = (pos - shift) @ turn  # back into the untouched clip's frame
    return float(np.linalg.norm(pos - truth, axis=-1)[:, body_joints(model)].mean() * unit * 100)


def reference_copy(case: Case, keys) -> np.ndarray:
    """The copy-the-reference baseline: q̂ at the suggested frame, placed, two-bone IK, refined."""
    model, body = case.model, SimplifiedBody(case.model)
    tol = 0.0005 / case.unit
    out = []
    for key in keys:
        q = body.place(case.qref[key.reference_frame], key)
        c = body.candidates(q[None], key, swivels=1)
        out.append(refine(model, c.pose(0, dict.fromkeys(LIMBS, 0), body), key, tolerance=tol).q)
    return np.stack(out)


def load_case(data: Path, path: Path) -> Case:
    clip = bvh.read_bvh(path)
    model = character_model(clip)[0]
    truth = clip.to_motion().world()[1]
    frames = [round(f) for f in np.linspace(0, len(truth) - 1, KEYS)]
    ref_path = next(data.glob(REFERENCES[path.name[:10]] + "*.bvh"))
    ref_clip = bvh.read_bvh(ref_path)
    qref = retarget(ref_clip.to_motion(), character_model(ref_clip)[0], model).q
    return Case(path.name[:10], model, metres_per_unit(clip), truth, frames, qref)


def run(case: Case, variant: str, data: Path, path: Path, default_q=None) -> dict:
    model, keys_truth, turn, shift = case.model, case.truth_pos, None, None
    if variant in ("rot90", "rot180"):
        turn, shift = yaw(np.radians(90 if variant == "rot90" else 180)), TURN_SHIFT * model.leg_length
    if variant == "upside-down":
        turn, shift = FLIP, TURN_SHIFT * model.leg_length
    if variant == "6ch":
        with tempfile.TemporaryDirectory() as tmp:
            rewritten = Path(tmp) / path.name
            bvh.write_bvh(rewritten, bvh.with_position_channels(bvh.read_bvh(path)))
            clip = bvh.read_bvh(rewritten)
        model = character_model(clip)[0]
        keys_truth = clip.to_motion().world()[1]
    keys = keyframes(model, keys_truth, case.frames, turn, shift)
    options = Options(mu="zero" if variant == "mu=0" else "estimated", metres_per_unit=case.unit)
    start = time.perf_counter()
    generator = Generator(model, keys, None if variant == "mu=0" else case.qref, options)
    result = generator.run()
    seconds = time.perf_counter() - start
    miss = misses_mm(model, result.keyframe_q, keys, case.unit)
    row = {"clip": case.name, "variant": variant, "met": float(np.mean(miss.max(1) <= TOLERANCE_MM)),
           "worst": float(miss.max()), "worst_at": "",
           "mpjpe": mpjpe_cm(model, result.keyframe_q, case.truth_pos[case.frames], case.unit, turn, shift),
           "copy": None, "turn": None, "seconds": seconds, "q": result.keyframe_q,
           "warnings": result.warnings}
    t, e = np.unravel_index(np.argmax(miss), miss.shape)
    row["worst_at"] = f"{EFFECTORS[e]}@{case.frames[t]}"
    if variant == "default":
        row["copy"] = mpjpe_cm(model, reference_copy(case, generator.keyframes), case.truth_pos[case.frames],
                               case.unit)
    if variant in ("rot90", "rot180") and default_q is not None:
        _, a = model.forward(result.keyframe_q)
        _, b = model.forward(default_q)
        body = body_joints(model)
        row["turn"] = float(np.linalg.norm((a - shift) @ turn - b, axis=-1)[:, body].max() * case.unit * 1000)
    return row


VARIANTS = ("default", "mu=0", "rot90", "rot180", "6ch", "upside-down")
HEADER = ("| clip | variant | keyframes within 1 mm | worst miss mm (where) | MPJPE cm | copy-the-reference "
          "MPJPE cm | turned vs default, max mm | time s |\n|---|---|---|---|---|---|---|---|")


def line(r: dict) -> str:
    def opt(v, fmt):
        return "" if v is None else format(v, fmt)
    return (f"| {r['clip']} | {r['variant']} | {100 * r['met']:.0f} % | {r['worst']:.3f} ({r['worst_at']}) | "
            f"{r['mpjpe']:.2f} | {opt(r['copy'], '.2f')} | {opt(r['turn'], '.3f')} | {r['seconds']:.2f} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--out", type=Path, default=REPO / "results")
    parser.add_argument("--clips", nargs="*", help="only clips whose file name contains one of these")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    args = parser.parse_args(argv)
    paths = sorted(p for p in args.data.glob("*.bvh") if not args.clips or any(c in p.name for c in args.clips))
    if not paths:
        parser.error(f"no .bvh clip in {args.data}" + (f" matching {args.clips}" if args.clips else ""))
    rows = []
    print(HEADER, flush=True)
    for path in paths:
        case = load_case(args.data, path)
        default_q = None
        for variant in args.variants:
            if variant == "6ch" and not hasattr(bvh, "with_position_channels"):
                continue
            r = run(case, variant, args.data, path, default_q)
            default_q = r["q"] if variant == "default" else default_q
            rows.append(r)
            print(line(r), flush=True)
    full = sum(r["met"] == 1.0 for r in rows)
    summary = (f"{full} of {len(rows)} rows have every keyframe within {TOLERANCE_MM:g} mm; "
               f"worst miss {max(r['worst'] for r in rows):.3f} mm.")
    print(summary)
    args.out.mkdir(parents=True, exist_ok=True)
    text = [
        "# Reach on every bundled clip", "",
        (f"Written by `python scripts/evaluate_reach.py` (one process, one BLAS thread). {KEYS} keyframes per clip, "
        "spread over the clip, targets = the clip's own wrists and ankles (reachable by construction); "
        "reference: the same subject's other take where there is one, else a clip of the other rig. "
        "Misses measured by FK of the keyframe poses, in the file's real unit."), "",
        HEADER, *map(line, rows), "", summary, "",
    ]
    (args.out / "reach.md").write_text("\n".join(text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
