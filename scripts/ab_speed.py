"""A/B check for speed work (issue 10): the same results to 1e-6, and the times.

Runs a fixed set of problems and saves their keyframe poses, frame poses and
objectives; with ``--against`` it compares them to a saved run of other code
(the largest difference per problem) and prints both runs' CPU times
(``time.process_time``, min of ``--repeat``: other processes on the machine
matter less than to wall clock). Problems:
the development pair's 7 keyframes (μ estimated and μ = 0), 40 even
keyframes, 10 walking keyframes against the 1,305-frame playground clip
(frames suggested), and 5 one-target moves on the 7 keyframes (regenerate).

    python scripts/ab_speed.py --save /tmp/a.npz            # on the old code
    python scripts/ab_speed.py --save /tmp/b.npz --against /tmp/a.npz
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import numpy as np
from bench import (
    DEV_REFERENCE_FRAMES,
    DEV_TRUTH_FRAMES,
    LONG_CHARACTER,
    LONG_REFERENCE,
    METRES_PER_UNIT,
    MOVE_M,
    REFERENCE,
    TRUTH,
    even,
    keyframes,
    options,
)

from core.bvh import read_bvh
from core.cli import character_model
from core.pipeline import Generator, Options
from core.retarget import retarget
from core.targets import EFFECTORS, Keyframe, Target


def problems(data: Path):
    """name -> a function returning (Result list, seconds)."""
    truth_clip, ref_clip = read_bvh(data / TRUTH), read_bvh(data / REFERENCE)
    char = character_model(truth_clip)[0]
    qref = retarget(ref_clip.to_motion(), character_model(ref_clip)[0], char).q
    _, world_pos = truth_clip.to_motion().world()
    dev = keyframes(world_pos, char, DEV_TRUTH_FRAMES, DEV_REFERENCE_FRAMES)
    forty = keyframes(world_pos, char, *even(40, len(world_pos), len(qref)))
    long_clip, long_ref = read_bvh(data / LONG_CHARACTER), read_bvh(data / LONG_REFERENCE)
    long_char = character_model(long_clip)[0]
    long_q = retarget(long_ref.to_motion(), character_model(long_ref)[0], long_char).q
    _, long_pos = long_clip.to_motion().world()
    walk = [Keyframe(int(f), {e: Target(long_pos[f, long_char.joint[e]].copy()) for e in EFFECTORS})
            for f in np.linspace(0, len(long_pos) - 1, 10).round().astype(int)]

    def run(model, keys, ref, opts):
        return lambda: [Generator(model, keys, ref, opts).run()]

    def moves():
        gen = Generator(char, dev, qref, options())
        out = [gen.run()]
        for t in np.linspace(1, len(dev) - 2, 5).round().astype(int):
            old = gen.keyframes[t].targets["right_hand"].position
            out.append(gen.move_target(int(t), "right_hand", old + [0.0, 0.0, MOVE_M / METRES_PER_UNIT]))
        return out

    zero = [replace(k, reference_frame=None) for k in dev]
    return {"dev 7": run(char, dev, qref, options()),
            "dev 7, mu = 0": run(char, zero, None, replace(options(), mu="zero")),
            "dev 40": run(char, forty, qref, options()),
            "walk 10 vs playground": run(long_char, walk, long_q, Options(metres_per_unit=0.01)),
            "dev 7, 5 moves": moves}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--save", type=Path, required=True)
    parser.add_argument("--against", type=Path)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    saved, times = {}, {}
    for name, fn in problems(args.data).items():
        fn()  # warm-up
        runs = []
        for _ in range(args.repeat):
            start = time.process_time()
            results = fn()
            runs.append(time.process_time() - start)
        times[name] = min(runs)
        for i, r in enumerate(results):
            saved[f"{name}|{i}|keyframe_q"] = r.keyframe_q
            saved[f"{name}|{i}|frames_q"] = r.frames_q
            saved[f"{name}|{i}|objective"] = np.array(r.report["objective"])
    for name, t in times.items():
        saved[f"{name}|time"] = np.array(t)
    np.savez(args.save, **saved)
    old = dict(np.load(args.against)) if args.against else {}
    worst = 0.0
    for name, t in times.items():
        line = f"{name:24s} {t * 1000:8.1f} ms"
        if old:
            keys = [k for k in saved if k.startswith(name + "|") and not k.endswith("|time")]
            diff = max(float(np.abs(saved[k] - old[k]).max()) for k in keys)
            worst = max(worst, diff)
            line += f"  was {float(old[name + '|time']) * 1000:8.1f} ms  max difference {diff:.2e}"
        print(line)
    if old:
        print(f"worst difference {worst:.2e} ({'same' if worst <= 1e-6 else 'DIFFERENT'} to 1e-6)")


if __name__ == "__main__":
    main()
