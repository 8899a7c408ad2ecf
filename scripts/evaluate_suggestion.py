"""Measure reference-frame suggestion (core.reference) where the true frame is known.

Every clip A in the data folder is matched against itself: keyframes at k
frames of A (evenly spread with jitter, k = 5, 7, 10; seeded), targets = A's
own wrists and ankles there (from the BVH's own FK), reference = A retargeted
onto itself (``retarget(clip.to_motion(), model, model).q``) and played at
0.7x, 1x or 1.4x by nearest-frame resampling (reference frame j shows A's
frame round(j * v)), so keyframe F's true reference frame is round(F / v).
Variants also turn the targets 90 or 180 degrees about the vertical (Y) and
move them (2.5 leg lengths sideways, 1.5 back), draw the keyframes inside a
30 % window of the clip only ("crop": the reference is the whole, longer
clip), give only two effectors (the right hand and the left foot), add
Gaussian noise to the targets (NOISE leg lengths per coordinate: a
performance that is similar, not identical), or play the reference with a
smoothly varying speed ("warp": 1 ± WARP, so the keyframes' spacing maps to
the clip only roughly; the truth is the reference frame showing the
keyframe's frame).

Per clip and variant: the share of keyframes whose suggested frame is within
±5 reference frames of the truth, the median |error| (frames) and the CPU time
of one call (median, ms; the reference FK given, as the pipeline does).
``--baseline REV`` (default: the commit before the heading/timing rework) runs
that revision's ``core/reference.py`` the same way, so before and after sit
in one report.

    python scripts/evaluate_suggestion.py [--data ../shared/data/cmu] [--out results/suggestion.md]
                                          [--baseline REV | --no-baseline]
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core import reference as current_reference
from core.bvh import read_bvh
from core.cli import character_model
from core.retarget import retarget
from core.targets import EFFECTORS, Keyframe, Target

BASELINE = "78c9c74"   # core/reference.py before heading invariance and the timing prior
WINDOW = 5             # frames: a suggestion this close to the truth counts as right
COUNTS = (5, 7, 10)    # keyframes per draw (one draw each)
NOISE = 0.05           # leg lengths: per-coordinate target noise of the "noise" variants (~5 cm)
WARP = 0.3             # the "warp" variants' local speed swings 1 ± WARP (one and a half cycles)
VARIANTS = [  # (label, speed ("warp" = time-warped), yaw degrees, crop, effectors, noise)
    *[(f"v={v:g} rot{a}", v, a, False, EFFECTORS, 0.0) for v in (0.7, 1.0, 1.4) for a in (0, 90, 180)],
    ("crop v=1", 1.0, 0, True, EFFECTORS, 0.0),
    ("crop v=1.4 rot90", 1.4, 90, True, EFFECTORS, 0.0),
    ("2 effectors v=1 rot90", 1.0, 90, False, ("right_hand", "left_foot"), 0.0),
    ("2 effectors v=0.7", 0.7, 0, False, ("right_hand", "left_foot"), 0.0),
    ("noise v=1 rot90", 1.0, 90, False, EFFECTORS, NOISE),
    ("noise v=1.4", 1.4, 0, False, EFFECTORS, NOISE),
    ("warp rot180", "warp", 180, False, EFFECTORS, 0.0),
    ("warp noise", "warp", 0, False, EFFECTORS, NOISE),
]


def load_baseline(rev: str):
    """``core/reference.py`` at git revision ``rev`` as a module inside package ``core``."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:core/reference.py"], check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / f"reference_{rev}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("core._reference_baseline", path)  # relative imports: core
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def keyframe_frames(n: int, k: int, rng: np.random.Generator, crop: bool) -> list[int]:
    """k sorted distinct frames of an n-frame clip: evenly spread with ±30 % jitter (inside a
    random 30 % window of the clip when ``crop``)."""
    lo, hi = 0, n - 1
    if crop:
        width = int(0.3 * n)
        lo = int(rng.integers(0, n - width))
        hi = lo + width - 1
    spots = np.linspace(lo, hi, k)
    step = (hi - lo) / max(k - 1, 1)
    frames = np.clip(np.round(spots + rng.uniform(-0.3, 0.3, k) * step), lo, hi).astype(int)
    frames[0], frames[-1] = max(frames[0], lo), min(frames[-1], hi)
    return sorted(set(frames.tolist()))


def shown_frames(n: int, speed) -> np.ndarray:
    """The (fractional) frame of an n-frame clip A that each reference frame shows: A played at
    ``speed``, or (``"warp"``) at a local speed swinging smoothly between 1 - WARP and 1 + WARP."""
    if speed == "warp":
        u = np.arange(n) / (n - 1)
        cycles = 1.5
        return (n - 1) * (u + WARP * np.sin(2 * np.pi * cycles * u) / (2 * np.pi * cycles))
    return np.arange(int((n - 1) / speed) + 1) * speed


def yaw_matrix(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def clip_rows(path: Path, impls: dict, seed: int) -> list[dict]:
    clip = read_bvh(path)
    model = character_model(clip)[0]
    q = retarget(clip.to_motion(), model, model).q
    _, truth_pos = clip.to_motion().world()
    n, leg = len(q), model.leg_length
    rows = []
    for vi, (label, speed, yaw, crop, effectors, noise) in enumerate(VARIANTS):
        tau = shown_frames(n, speed)
        ref_q = q[np.clip(np.round(tau), 0, n - 1).astype(int)]
        ref_pos = model.forward(ref_q)[1]
        turn, shift = yaw_matrix(yaw), (np.array([2.5, 0.0, -1.5]) * leg if yaw else np.zeros(3))
        rng = np.random.default_rng([seed, vi, len(path.name)])
        problems = []
        for k in COUNTS:
            frames = keyframe_frames(n, k, rng, crop)
            keys = [Keyframe(f, {e: Target(turn @ truth_pos[f, model.joint[e]] + shift
                                           + rng.normal(0.0, noise * leg, 3)) for e in effectors})
                    for f in frames]
            truth = [int(np.argmin(np.abs(tau - f))) for f in frames]
            problems.append((keys, truth))
        for name, impl in impls.items():
            errors, times = [], []
            for keys, truth in problems:
                start = time.process_time()  # CPU time: a busy shared machine does not count
                got = impl.suggest_reference_frames(model, ref_q, keys, ref_pos)
                times.append(time.process_time() - start)
                errors += [abs(g - t) for g, t in zip(got, truth, strict=True)]
            errors = np.array(errors)
            rows.append({"clip": path.name, "variant": label, "impl": name, "n": len(errors),
                         "within": int(np.sum(errors <= WINDOW)), "median": float(np.median(errors)),
                         "ms": 1000 * float(np.median(times)), "max_ms": 1000 * float(np.max(times)),
                         "frames": len(ref_q)})
    return rows


DEV_TRUTH, DEV_REF = "cmu_115_10_pickup_box_bend_waist_30fps.bvh", "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
DEV_FRAMES = [0, 11, 21, 36, 48, 63, 84]      # 115_10 keyframes (tests/dev_problem.py)
DEV_PICKED = [0, 12, 24, 40, 56, 72, 90]      # the same phases in 115_02, picked by hand
PLAYGROUND = "cmu_001_08_playground_climb_sit_dangle_lower_to_ground_ccbase_60fps.bvh"


def cross_take(data: Path, impls: dict) -> list[str]:
    """The dev problem (115_10 targets, 115_02 reference) against the hand-picked frames, and the same
    targets against the long playground clip (no true frames there: the spacing is what counts)."""
    truth_clip = read_bvh(data / DEV_TRUTH)
    char = character_model(truth_clip)[0]
    pos = truth_clip.to_motion().world()[1]
    keys = [Keyframe(f, {e: Target(pos[f, char.joint[e]]) for e in EFFECTORS}) for f in DEV_FRAMES]
    intro = (f"Dev problem: 115_10 keyframes {DEV_FRAMES} against 115_02 (hand-picked {DEV_PICKED}); "
             "the same targets against the 1305-frame playground clip (no such motion there; "
             "spans = clip frames between consecutive suggestions, keyframe spans "
             f"{np.diff(DEV_FRAMES).tolist()}). No frame of the playground is a box pickup, so its summed "
             "cost is nearly flat in the time scale (0.32-0.36 over s = 0.3-1.4): the chosen pace moves "
             "with small changes of the retargeted clip (s = 1.2, [1180, ..., 1286], and s = 0.3, "
             "[432, ..., 458], were both measured while core.retarget was being edited); what holds is one "
             "pace, no one-frame steps.")
    lines = ["", "## Another take, another motion", "", intro, "",
             "| implementation | 115_02 frames | |error| vs hand-picked | playground frames | playground spans |",
             "|---|---|---|---|---|"]
    refs = {}
    for name in (DEV_REF, PLAYGROUND):
        clip = read_bvh(data / name)
        refs[name] = retarget(clip.to_motion(), character_model(clip)[0], char).q
    for label, impl in impls.items():
        dev = impl.suggest_reference_frames(char, refs[DEV_REF], keys)
        play = impl.suggest_reference_frames(char, refs[PLAYGROUND], keys)
        errors = [abs(a - b) for a, b in zip(dev, DEV_PICKED, strict=True)]
        lines.append(f"| {label} | {dev} | {errors} | {play} | {np.diff(play).tolist()} |")
    return lines


def short(name: str) -> str:
    parts = name.split("_")
    return "_".join(parts[1:3]) + " " + parts[3]


def report(rows: list[dict], impls: list[str]) -> str:
    intro = ("Produced by `python scripts/evaluate_suggestion.py` (see its docstring for the protocol). "
             f"Within = share of keyframes suggested within ±{WINDOW} reference frames of the true frame; "
             "median = median |error| in reference frames; ms = median CPU time of one call "
             "(reference FK given), over the 3 draws (5, 7, 10 keyframes).")
    lines = ["# Reference-frame suggestion: accuracy where the truth is known", "", intro, ""]
    lines += ["## Overall", "", "| implementation | keyframes | within ±5 | median |error| | median ms | max ms |",
              "|---|---|---|---|---|---|"]
    for impl in impls:
        sel = [r for r in rows if r["impl"] == impl]
        n, w = sum(r["n"] for r in sel), sum(r["within"] for r in sel)
        lines.append(f"| {impl} | {n} | {100 * w / n:.1f} % | {np.median([r['median'] for r in sel]):.1f} "
                     f"| {np.median([r['ms'] for r in sel]):.2f} | {max(r['max_ms'] for r in sel):.2f} |")
    for key, title in (("clip", "Per clip"), ("variant", "Per variant")):
        lines += ["", f"## {title} (within ±5)", "", f"| {key} | " + " | ".join(impls) + " |",
                  "|---|" + "---|" * len(impls)]
        for value in dict.fromkeys(r[key] for r in rows):
            cells = []
            for impl in impls:
                sel = [r for r in rows if r["impl"] == impl and r[key] == value]
                cells.append(f"{100 * sum(r['within'] for r in sel) / sum(r['n'] for r in sel):.0f} %")
            lines.append(f"| {short(value) if key == 'clip' else value} | " + " | ".join(cells) + " |")
    lines += ["", "## Every clip and variant", "",
              "| clip | ref frames | variant | " + " | ".join(f"{i} within / median / ms" for i in impls) + " |",
              "|---|---|---|" + "---|" * len(impls)]
    for clip in dict.fromkeys(r["clip"] for r in rows):
        for variant in dict.fromkeys(r["variant"] for r in rows):
            sel = {r["impl"]: r for r in rows if r["clip"] == clip and r["variant"] == variant}
            first = next(iter(sel.values()))
            cells = [f"{100 * sel[i]['within'] / sel[i]['n']:.0f} % / {sel[i]['median']:.0f} / {sel[i]['ms']:.1f}"
                     for i in impls]
            lines.append(f"| {short(clip)} | {first['frames']} | {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "suggestion.md")
    parser.add_argument("--baseline", default=BASELINE, help="git revision of the 'before' core/reference.py")
    parser.add_argument("--no-baseline", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    impls = {} if args.no_baseline else {f"before ({args.baseline})": load_baseline(args.baseline)}
    impls["after"] = current_reference
    rows = []
    for path in sorted(args.data.glob("*.bvh")):
        start = time.perf_counter()
        clip = clip_rows(path, impls, args.seed)
        rows += clip
        shares = {i: [(r["within"], r["n"]) for r in clip if r["impl"] == i] for i in impls}
        summary = ", ".join(f"{i}: {100 * sum(w for w, _ in v) / sum(n for _, n in v):.0f} %" for i, v in shares.items())
        print(f"{path.name}: {summary} ({time.perf_counter() - start:.1f} s)", flush=True)
    text = report(rows, list(impls)) + "\n".join(cross_take(args.data, impls)) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
