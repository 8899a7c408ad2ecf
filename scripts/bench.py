"""Benchmark the generator (issue item 9) and print a markdown table.

On the development pair (character 115_10, reference 115_02, targets = the
truth's wrists and ankles), one process, one BLAS thread:

1. generate time (fresh ``Generator`` + ``run``, mean of 3) for 5, 10, 20 and
   40 keyframes sampled evenly over 115_10, reference frames mapped
   proportionally onto 115_02;
2. regenerate time after moving one target (``Generator.move_target``, the
   right wrist moved 5 cm forward), 20 moves over every keyframe in turn
   (median and max); in Blender, 20 drags through the Regenerate operator
   (``scripts/bench_blender.py``, the metarig);
3. 10 keyframes of a CC character (003_01 walk, its own wrists and ankles,
   spread over the clip) with the 1,305-frame playground clip as the
   reference, reference frames suggested (generate as in 1, FK of the
   reference included);
4. ``python -m core generate`` on the development pair as a whole process
   (wall clock, imports included), mean of 3;
5. value iteration vs Q-learning on the real upper chain (``search._last``
   after a solve): time of ``value_iteration`` and of ``q_learning`` with
   doubling episode counts until ``path_value`` reaches the DP optimum.

Method: μ estimated, σ = σ_c = 0.25 (method (c) of ``scripts/evaluate.py``),
search defaults otherwise. Writes ``results/bench.md``: issue 10's goals
first (with the FK floor: every pose one 7-keyframe generate poses, counted,
then posed again in one batch), then every benchmark.

    python scripts/bench.py [--data ../shared/data/cmu] [--out results]
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy is imported

import argparse
import cProfile
import json
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import numpy as np
from evaluate import code_version

from core.bvh import read_bvh
from core.cli import character_model
from core.config import ADDON
from core.pipeline import Generator, Options
from core.refine import canonical
from core.retarget import retarget
from core.search import Settings, path_value, q_learning, value_iteration
from core.targets import EFFECTORS, Keyframe, Target, dump_targets

METRES_PER_UNIT = 0.056444
SIGMA_C = 0.25
TRUTH = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
DEV_TRUTH_FRAMES = [0, 11, 21, 36, 48, 63, 84]
DEV_REFERENCE_FRAMES = [0, 12, 24, 40, 56, 72, 90]
MOVE_M = 0.05
LONG_CHARACTER = "cmu_003_01_walk_uneven_terrain_ccbase_60fps.bvh"
LONG_REFERENCE = "cmu_001_08_playground_climb_sit_dangle_lower_to_ground_ccbase_60fps.bvh"
#: a regenerate's stages: (file, function) whose cumulative time is the stage's
REGENERATE_STAGES = {
    "limb IK (hierarchy.solve_limb)": ("core/hierarchy.py", "solve_limb"),
    "seeds (hierarchy.solve_upper)": ("core/hierarchy.py", "solve_upper"),
    "upper sampling (hierarchy.upper_candidates)": ("core/hierarchy.py", "upper_candidates"),
    "balance of the candidates (search._balance_cost)": ("core/search.py", "_balance_cost"),
    "limb-pair tables (search._limb_pair)": ("core/search.py", "_limb_pair"),
    "k-best completions (search._completion)": ("core/search.py", "_completion"),
    "polish (pipeline._refine)": ("core/pipeline.py", "_refine"),
    "interpolation (interpolate_keyframes)": ("core/interpolate.py", "interpolate_keyframes"),
}


def stage_shares(stats: dict, top: str) -> dict[str, float]:
    """Each of ``REGENERATE_STAGES``' cumulative time as a share of function ``top``'s (cProfile stats)."""
    total = sum(v[3] for k, v in stats.items() if k[2] == top)
    return {stage: sum(v[3] for k, v in stats.items() if k[0].endswith(f) and k[2] == fn) / total
            for stage, (f, fn) in REGENERATE_STAGES.items()}


def options() -> Options:
    return Options(mu="estimated", sigma=SIGMA_C, sigma_c=SIGMA_C, metres_per_unit=METRES_PER_UNIT,
                   settings=Settings())


def keyframes(world_pos, char, frames, ref_frames) -> list:
    return [Keyframe(int(f), {e: Target(world_pos[f, char.joint[e]].copy()) for e in EFFECTORS},
                     reference_frame=int(r)) for f, r in zip(frames, ref_frames, strict=True)]


def even(n: int, n_truth: int, n_ref: int) -> tuple[np.ndarray, np.ndarray]:
    frames = np.round(np.linspace(0, n_truth - 1, n)).astype(int)
    return frames, np.round(frames * (n_ref - 1) / (n_truth - 1)).astype(int)


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--out", type=Path, default=REPO / "results")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    truth_clip, ref_clip = read_bvh(args.data / TRUTH), read_bvh(args.data / REFERENCE)
    char = character_model(truth_clip)[0]
    qref = retarget(ref_clip.to_motion(), character_model(ref_clip)[0], char).q
    _, world_pos = truth_clip.to_motion().world()
    n_truth, n_ref = len(world_pos), len(qref)
    Generator(char, keyframes(world_pos, char, [0, 40], [0, 40]), qref, options()).run()  # warm-up, untimed

    lines = ["| benchmark | setting | time | notes |", "|---|---|---|---|"]
    goals = {}
    # 1. generate
    dev_keys = keyframes(world_pos, char, DEV_TRUTH_FRAMES, DEV_REFERENCE_FRAMES)
    for n, keys in [(7, dev_keys), *((n, keyframes(world_pos, char, *even(n, n_truth, n_ref)))
                                    for n in (5, 10, 20, 40))]:
        runs = []
        for _ in range(3):
            gen = Generator(char, keys, qref, options())
            result, seconds = timed(gen.run)
            runs.append(seconds + gen.timings["rewards"])  # construction (rewards) + run
        t = gen.timings
        goals[n if keys is not dev_keys else "dev"] = min(runs)
        # keyframes the polish moved (``Generator._refine`` starts from the searched pose canonical and clipped),
        # and how many of them were searched with the CoM outside the support (B_p = w softplus(-margin / s)
        # above w ln 2)
        searched = np.clip(canonical(gen.solution.q, gen.options.refine), char.lower, char.upper)
        moved = [t for t in range(len(keys)) if np.abs(result.keyframe_q[t] - searched[t]).max() > 1e-9]
        outside = gen.search.settings.balance_weight * np.log(2.0)
        goals[f"polished {n}"] = (len(moved), sum(result.report["keyframes"][t]["search_balance_cost"] > outside
                                                  for t in moved))
        label = "7 keyframes (the evaluation's)" if keys is dev_keys else f"{n} keyframes (even)"
        lines.append(f"| generate | {label} | {np.mean(runs):.3f} s (mean of 3; "
                     f"min {min(runs):.3f}) | search {t['search']:.3f} s, refine {t['refine']:.3f} s, "
                     f"max effector error {result.report['max_effector_error_mm']:.3f} mm |")

    # 3. a long reference (reference frames suggested over 1,305 frames), a CC character in centimetres
    long_clip, long_ref = read_bvh(args.data / LONG_CHARACTER), read_bvh(args.data / LONG_REFERENCE)
    long_char = character_model(long_clip)[0]
    long_q = retarget(long_ref.to_motion(), character_model(long_ref)[0], long_char).q
    _, long_pos = long_clip.to_motion().world()
    frames = np.linspace(0, len(long_pos) - 1, 10).round().astype(int)
    long_keys = [Keyframe(int(f), {e: Target(long_pos[f, long_char.joint[e]].copy()) for e in EFFECTORS})
                 for f in frames]
    runs = []
    for _ in range(3):
        start = time.perf_counter()
        result = Generator(long_char, long_keys, long_q, Options(metres_per_unit=0.01)).run()
        runs.append(time.perf_counter() - start)
    lines.append(f"| generate | 10 keyframes of {LONG_CHARACTER[4:10]}, reference {LONG_REFERENCE[4:10]} "
                 f"({len(long_q)} frames, frames suggested) | {np.mean(runs):.3f} s (mean of 3; min {min(runs):.3f}) "
                 f"| max effector error {result.report['max_effector_error_mm']:.3f} mm |")

    # 4. the command line as a whole process, its bytecode compiled first (as pip's install compiles it, and as
    # any Python that may write its cache has it after a first run): where PYTHONDONTWRITEBYTECODE is set (this
    # machine), each process compiled every module changed since its cache was last written again (`-X importtime`:
    # core.model 17.8 -> 7.0 ms, core.hierarchy 14.8 -> 2.1, core.refine 12.4 -> 1.4, core.reference 8.5 -> 1.9)
    subprocess.run([sys.executable, "-m", "compileall", "-q", "core"], cwd=REPO, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        targets = Path(tmp) / "targets.json"
        targets.write_text(json.dumps(dump_targets(dev_keys)))
        runs = []
        for _ in range(3):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "core", "generate", "--character", str(args.data / TRUTH),
                            "--reference", str(args.data / REFERENCE), "--targets", str(targets),
                            "--out", str(Path(tmp) / "out.bvh"), "--report", str(Path(tmp) / "report.json")],
                           cwd=REPO, check=True, capture_output=True)
            runs.append(time.perf_counter() - start)
    lines.append(f"| `python -m core generate` as a process | 7 keyframes (the evaluation's) | {np.mean(runs):.2f} s "
                 f"(mean of 3; min {min(runs):.2f}) | imports (bytecode compiled beforehand), BVH reading, retargeting, generate, writing |")
    goals["process"] = min(runs)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import core.cli"], cwd=REPO, check=True)
    goals["imports"] = time.perf_counter() - start

    # the FK floor: every pose a 7-keyframe generate poses, in one batch
    counted = []  # (poses, seconds) of each FK call while counting
    forward = char.forward

    def counting(q, full=True):
        start = time.perf_counter()
        out = forward(q, full)
        counted.append((len(np.atleast_2d(q)), time.perf_counter() - start))
        return out

    char.forward = counting
    profiler = cProfile.Profile()  # and where a generate's time goes
    profiler.enable()
    Generator(char, dev_keys, qref, options()).run()
    profiler.disable()
    char.forward = forward
    goals["generate split"] = stage_shares(pstats.Stats(profiler).stats, "run")
    goals["generate calls"] = pstats.Stats(profiler).total_calls
    profiler = cProfile.Profile()  # and a 40-keyframe generate's
    profiler.enable()
    Generator(char, keyframes(world_pos, char, *even(40, n_truth, n_ref)), qref, options()).run()
    profiler.disable()
    goals["generate split 40"] = stage_shares(pstats.Stats(profiler).stats, "run")
    batch = np.zeros((sum(n for n, _ in counted), char.dof))  # FK's time does not depend on the angles
    floor = min(timed(lambda: char.forward(batch, full=False))[1] for _ in range(5))
    goals["fk"] = (len(batch), len(counted), floor)

    # 2. regenerate after moving one target: 20 drags, every keyframe in turn
    for keys, label in [(dev_keys, "7"), (keyframes(world_pos, char, *even(40, n_truth, n_ref)), "40")]:
        gen = Generator(char, keys, qref, options())
        gen.run()
        moves, rebuilt, rows, pairs, whole_pairs = [], [], gen.search.rows_built, gen.search.pairs_built, []
        counted = []  # the 7-keyframe drags' FK calls, timed within them
        if label == "7":
            char.forward = counting
        for t in (np.arange(20) % len(keys) if label == "7" else np.linspace(0, len(keys) - 1, 20).round().astype(int)):
            old = gen.keyframes[t].targets["right_hand"].position
            before = gen.search.rebuilt
            result, seconds = timed(lambda t=t, old=old, gen=gen: gen.move_target(
                int(t), "right_hand", old + np.array([0.0, 0.0, MOVE_M / METRES_PER_UNIT])))
            moves.append(seconds)
            rebuilt.append(gen.search.rebuilt - before)
            sizes = [len(gen.search.candidates(s).q) for s in range(len(keys))]
            whole_pairs.append(4 * sum(sizes[p] * sizes[p + 1] for p in range(t - 2, t + 2) if 0 <= p < len(keys) - 1))
        char.forward = forward
        goals[f"regenerate {label}"] = (np.median(moves), max(moves))
        fk_moves = list(counted)
        rows = (gen.search.rows_built - rows) / len(moves)
        pairs = ((gen.search.pairs_built - pairs) / len(moves), np.mean(whole_pairs))
        if label == "7":  # where a regenerate's time goes: 20 drags back (-5 cm), profiled
            profiler = cProfile.Profile()
            profiler.enable()
            for t in np.arange(20) % len(keys):
                old = gen.keyframes[t].targets["right_hand"].position
                gen.move_target(int(t), "right_hand", old - np.array([0.0, 0.0, MOVE_M / METRES_PER_UNIT]))
            profiler.disable()
            goals["split"] = stage_shares(pstats.Stats(profiler).stats, "move_targets")
            one_move = np.zeros((round(sum(n for n, _ in fk_moves) / 20), char.dof))  # a move's poses in one batch
            goals["regenerate work"] = (pstats.Stats(profiler).total_calls / 20, len(one_move), len(fk_moves) / 20,
                                        sum(s for _, s in fk_moves) / 20,
                                        min(timed(lambda m=one_move: char.forward(m, full=False))[1] for _ in range(5)))
            goals["rows"] = (rows, np.mean(rebuilt) * gen.search.settings.upper, *pairs)
        lines.append(f"| regenerate after moving one target | {label} keyframes, right wrist +5 cm, 20 drags over "
                     f"every keyframe | median {np.median(moves) * 1000:.1f} ms, max {max(moves) * 1000:.1f} | "
                     f"candidate sets rebuilt per move: {sorted(set(rebuilt))}, {rows:.1f} candidate postures "
                     f"built per move (the rest known), {pairs[0]:.0f} of the {pairs[1]:.0f} upper-candidate pairs "
                     f"(per limb, summed) of the 4 tables around the moved keyframe computed (the reference frames are "
                     f"given, so μ and σ stay); max effector error after the "
                     f"last move {result.report['max_effector_error_mm']:.3f} mm |")

    # 5. value iteration vs Q-learning on the real upper chain
    for keys, label in [(dev_keys, "7"), (keyframes(world_pos, char, *even(40, n_truth, n_ref)), "40")]:
        gen = Generator(char, keys, qref, options())
        gen.run()
        nodes, edges = gen.search._last
        reps = 200
        start = time.perf_counter()
        for _ in range(reps):
            path, optimum = value_iteration(nodes, edges)
        vi = (time.perf_counter() - start) / reps
        optimum = path_value(nodes, edges, path)
        sizes = f"{len(nodes)} keyframes x {len(nodes[0])} upper candidates"
        lines.append(f"| value iteration | upper chain, {sizes} | {vi * 1e6:.0f} µs (mean of {reps}) | "
                     f"optimum return {optimum:.4f} |")
        episodes, found, tried = 250, None, []
        while episodes <= 256000:
            ql_path, seconds = timed(lambda e=episodes, n=nodes, g=edges: q_learning(n, g, episodes=e, seed=0))
            value = path_value(nodes, edges, ql_path)
            tried.append(f"{episodes}: {value:.4f}")
            if value >= optimum - 1e-9 * max(1.0, abs(optimum)):
                found = (episodes, seconds)
                break
            episodes *= 2
        if found:
            lines.append(f"| Q-learning to the same return | upper chain, {sizes} | {found[1] * 1000:.1f} ms "
                         f"({found[0]} episodes; {found[1] / vi:.0f}x value iteration) | return by episodes "
                         f"(seed 0): {'; '.join(tried)} |")
        else:
            lines.append(f"| Q-learning to the same return | upper chain, {sizes} | not reached by "
                         f"{episodes // 2} episodes | return by episodes (seed 0): {'; '.join(tried)} |")

    blender = json.loads(subprocess.run([sys.executable, str(REPO / "scripts" / "bench_blender.py"), "--no-write",
                                         "--json", "--data", str(args.data)], cwd=REPO, check=True,
                                        capture_output=True, text=True).stdout.strip().splitlines()[-1])
    live_delay = ADDON.live_delay
    poses, calls, floor = goals["fk"]

    def row(name, value, goal, met):
        return f"| {name} | {value} | {goal} | {'' if met is None else 'met' if met else 'not met'} |"

    reg, reg40 = goals["regenerate 7"], goals["regenerate 40"]
    split = "; ".join(f"{k} {v * 100:.0f} %" for k, v in goals["split"].items())
    generate_split = "; ".join(f"{k} {v * 100:.0f} %" for k, v in goals["generate split"].items())
    split40 = goals["generate split 40"]
    growing = max(split40, key=lambda k: split40[k] - goals["generate split"][k])
    built, whole, pairs_built, pairs_whole = goals["rows"]
    py_calls, fk_poses, fk_calls, fk_inside, fk_floor = goals["regenerate work"]
    goal_lines = [
        "| benchmark | measured | goal | |", "|---|---|---|---|",
        row("generate, 7 keyframes", f"{goals['dev']:.3f} s", "≤ 0.12 s", goals["dev"] <= 0.12),
        row("generate, 40 keyframes", f"{goals[40]:.3f} s = {goals[40] / goals['dev']:.1f} × the 7-keyframe time",
            "≤ 6 ×", goals[40] <= 6 * goals["dev"]),
        row("regenerate after one drag, core, median / max of 20 drags at every keyframe (7 keyframes)",
            f"{reg[0] * 1000:.0f} / {reg[1] * 1000:.0f} ms", "≤ 16 / 33 ms", reg[0] <= 0.016 and reg[1] <= 0.033),
        row("the same, 40 keyframes", f"{reg40[0] * 1000:.0f} / {reg40[1] * 1000:.0f} ms", "(no goal)", None),
        row(f"regenerate in Blender (operator call, bake included), median of {blender['drags']} drags, "
            f"{blender['rig']}", f"{blender['median_ms']:.0f} ms (max {blender['max_ms']:.0f}; "
            + ", ".join(f"{k} {v * 100:.0f} %" for k, v in blender["split"].items()) + ")", "≤ 33 ms",
            blender["median_ms"] <= 33),
        row("live mode: drag → baked pose visible (the preview, at once; the re-learn follows "
            f"{live_delay * 1000:.0f} ms after the drag pauses)", f"{blender['preview_median_ms']:.0f} ms median "
            f"(max {blender['preview_max_ms']:.0f}), re-learnt pose {live_delay * 1000 + blender['median_ms']:.0f} ms "
            "after the pause", "≤ 50 ms", blender["preview_median_ms"] <= 50),
        row("`python -m core generate` process, 7 keyframes", f"{goals['process']:.2f} s (`import core.cli` "
            f"alone {goals['imports']:.2f} s)", "≤ 0.6 s", goals["process"] <= 0.6),
        row("generate / FK floor (all its poses in one batch)", f"{goals['dev'] / floor:.1f} × ({poses} poses in "
            f"{calls} FK calls; one batch {floor * 1000:.1f} ms)", "≤ 2 ×", goals["dev"] / floor <= 2),
    ]
    text = "\n".join(["# Benchmarks", "",
                      ("Generated by `python scripts/bench.py`: one process, OMP/OPENBLAS/MKL_NUM_THREADS=1, "
                      f"after one untimed warm-up; μ estimated, σ = {SIGMA_C} rad, search defaults "
                      f"{vars(Settings())}; development pair 115_10 / 115_02; {os.cpu_count()} CPUs visible, "
                      "other processes may share them (times are wall clock). The machine's speed varies between "
                      f"runs (a shared virtual machine): the FK floor's batch, a fixed workload, took {floor * 1000:.1f} "
                      "ms in this run; compare runs by it. "
                      f"Code: {code_version()}."), "", "## Issue 10's goals", "", *goal_lines, "",
                      ("Where a core regenerate's time goes (the 7-keyframe drags again under cProfile, shares of "
                       f"`move_targets`; the profiler inflates Python-heavy parts): {split}. The Blender split is "
                       "in its row (solve = the core's `move_targets`)."), "",
                      ("Where a 7-keyframe generate's time goes (shares of `Generator.run`, the same stages): "
                       f"{generate_split}."), "",
                      "### What is left, and why", "",
                      ("- **Regenerate** rebuilds the moved keyframe's candidates and, in part, its neighbours': "
                       "their candidates are seeded from the moved keyframe's solved seed too (issue 7's "
                       "neighbour seeds, which quality needs: `Search._seeds`), so the 4 tables around them change. "
                       "A neighbour builds only the "
                       f"postures sampled around that seed: {built:.1f} postures per move against {whole:.1f} for "
                       "whole sets; the tables compute only the limb pairs of new postures (`Search._limb_pair`): "
                       f"{pairs_built:.0f} upper-candidate pairs per move (per limb, summed) against {pairs_whole:.0f} "
                       "for the 4 tables whole. What is left is the per-posture work itself (limb IK, seeds, sampling and "
                       "tables: their shares above)."),
                      (f"- **What a regenerate is made of**: {py_calls:,.0f} calls a move (cProfile's count of "
                       "Python functions and C built-ins; numpy's ufuncs and operators are not counted), "
                       f"{reg[0] / py_calls * 1e6:.1f} µs of the median move each on average; a 7-keyframe generate "
                       f"{goals['generate calls']:,}. Its FK: {fk_poses} poses a move in {fk_calls:.0f} calls, "
                       f"{fk_inside * 1000:.1f} ms of the move, {fk_floor * 1000:.1f} ms as one batch: batching FK "
                       f"whole would save {(fk_inside - fk_floor) * 1000:.1f} ms. The rest is the stages' shares above, "
                       "each working on one keyframe's postures, one limb or one seed at a time."),
                      (f"- **Generate, 7 keyframes**: {goals['dev']:.3f} s; the same stages for every keyframe, "
                       "and the polish's check of each pose (it moved "
                       f"{goals['polished 7'][0]} of them)."),
                      (f"- **Generate, 40 keyframes**: {goals[40] / goals['dev']:.1f} × the 7-keyframe time for "
                       f"{40 / 7:.1f} × the keyframes ({goals['dev'] / 7 * 1000:.0f} ms a keyframe at 7, "
                       f"{goals[40] / 40 * 1000:.0f} ms at 40). The stage that grows most is {growing}: "
                       f"{goals['generate split'][growing] * 100:.0f} % of the 7-keyframe generate, "
                       f"{split40[growing] * 100:.0f} % at 40 (the 40-keyframe shares: "
                       + "; ".join(f"{k} {v * 100:.0f} %" for k, v in split40.items()) + "). The polish moves only a pose "
                       "that misses a target or leaves the centre of mass outside the support: "
                       f"{goals['polished 7'][0]} of the 7 keyframes, {goals['polished 40'][0]} of the 40 "
                       f"({goals['polished 40'][1]} of them searched with the centre of mass outside), each a "
                       "Levenberg-Marquardt solve on finite differences of D + 1 poses (and `steady`'s SLSQP where "
                       "that leaves the centre of mass further out), so the ratio follows what the keyframes hold, "
                       "not their number alone."),
                      (f"- **Regenerate in Blender**: {blender['median_ms']:.0f} ms, the core's regenerate "
                       f"{blender['split']['solve (core)'] * 100:.0f} % of it (above); the bake, the measurement "
                       "on the deforming bones and the reading of the targets the rest (its row)."),
                      (f"- **Live preview**: {blender['preview_median_ms']:.0f} ms: the polish of the dragged "
                       "keyframe (`refine`: Levenberg-Marquardt, each Jacobian a finite difference of one batched "
                       "FK and balance of D + 1 poses), the bake of the frames beside it and the reading of the "
                       "targets: " + ", ".join(f"{k} {v * 100:.0f} %" for k, v in blender["preview_split"].items())
                       + " (profiled)."),
                      (f"- **The process**: `import core.cli` alone takes {goals['imports']:.2f} s of the 0.6 s "
                       "(numpy, and scipy's `spatial` package, which `spatial.transform` and `ConvexHull` import "
                       "whole, and `optimize`); the generate comes on top."),
                      (f"- **The FK floor**: the generate's {poses} poses take {floor * 1000:.1f} ms as one batch, "
                       f"against its {goals['dev']:.3f} s; the rest is the stages above."), "",
                      "## All benchmarks", "", *lines, ""])
    (args.out / "bench.md").write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
