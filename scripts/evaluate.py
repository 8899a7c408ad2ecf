"""Evaluate keyframe pose generation against held-out mocap (issue item 8; paper Fig. 3).

Development pair (``../shared/data/cmu``): character and truth = CMU 115_10
(pick up a box, bend from the waist), reference = 115_02 (same subject,
another take). Seven keyframes at the motion's phases; the targets are the
truth's wrists and ankles. Methods:

* (a) reference copy: the retargeted reference pose at the matched frame,
  placed onto the targets (``SimplifiedBody.place``), limbs fixed by two-bone
  IK (one swivel: the reference's own), polished by ``core.refine.refine``;
* (b) μ = 0 (the paper's baseline; no reference seen), σ = σ_c;
* (c) μ estimated from the reference (the paper's method), σ = σ_c;
* (d) our best: the variant with the lowest MPJPE among those listed in the
  output (tuned on this pair, so it is checked on a second pair too);
* oracle: the truth itself retargeted to the model (``retarget`` onto its own skeleton), the floor
  the model can reach.

Metrics per method (over the keyframes): effector error (max / mean, mm),
MPJPE over the skeleton's non-end-site joints vs the truth (cm), mean
joint-angle error over the angle DOF vs the oracle's angles (degrees), CoM
inside the support polygon (all keyframes, and the double-support ones),
wall-clock time (one process, one BLAS thread).

Writes ``results/evaluation.md`` and ``results/fig3.png`` and prints the table.

    python scripts/evaluate.py [--data ../shared/data/cmu] [--out results]
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy is imported

import argparse
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import numpy as np
from figures import render_grid, sides_from_names

from core.bvh import read_bvh
from core.cli import character_model
from core.config import RewardConfig
from core.hierarchy import LIMBS, SimplifiedBody, planted_feet
from core.pipeline import Generator, Options
from core.reference import suggest_reference_frames
from core.refine import refine
from core.retarget import retarget
from core.search import Settings, support_margins
from core.targets import EFFECTORS, Keyframe, Target

CM_PER_UNIT = 5.6444          # CMU units: 1 unit = 0.056444 m
METRES_PER_UNIT = 0.056444
SIGMA_C = 0.25                # Options.sigma_c default
TRUTH = "cmu_115_10_pickup_box_bend_waist_30fps.bvh"
REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
SECOND = "cmu_115_06_pickup_box_bend_knees_30fps.bvh"
PHASES = ("stand", "reach down", "lowest", "lift", "hold high", "put back", "stand")
TIME_BUDGET = 1.0             # s: (d) must keep the "7 keyframes in < 1 s" target
DEV_TRUTH_FRAMES = [0, 11, 21, 36, 48, 63, 84]
DEV_REFERENCE_FRAMES = [0, 12, 24, 40, 56, 72, 90]


@dataclass
class Pair:
    """A character/truth clip, a reference clip, and keyframes on them."""

    label: str
    char: object
    truth_pos: np.ndarray          # (N, J, 3) truth world joint positions
    q_truth: np.ndarray            # (N, D) the truth retargeted to the model (oracle)
    qref: np.ndarray               # (M, D) the reference retargeted to the model
    keys: list
    frames: list
    ref_frames: list
    timings: dict = field(default_factory=dict)


@dataclass
class Row:
    name: str
    q: np.ndarray                  # (T, D) keyframe poses
    seconds: float
    effector_mm: np.ndarray        # (T, 4)
    com_inside: list
    note: str = ""


def phase_frames(hand_height: np.ndarray) -> list[int]:
    """Seven keyframes of a pick-up clip from its mean wrist height (file units).

    stand = 0; reach down = last frame before the lowest point still within
    0.5 units of the start height; lowest = argmin; lift = first frame after
    the lowest reaching 75 % of the way up to the maximum; hold high = first
    frame within 0.1 of the maximum; put back = last such frame; stand = 8
    frames before the end. (On 115_10 this gives 0, 11, 22, 37, 48, 65, 84
    against the hand-picked 0, 11, 21, 36, 48, 63, 84.)
    """
    h = np.asarray(hand_height)
    low = int(np.argmin(h))
    reach = int(np.nonzero(h[:low] >= h[0] - 0.5)[0][-1])
    top = h[low:].max()
    lift = low + int(np.nonzero(h[low:] >= h[low] + 0.75 * (top - h[low]))[0][0])
    high = np.nonzero(h >= top - 0.1)[0]
    return [0, reach, low, lift, int(high[0]), int(high[-1]), len(h) - 8]


def load_pair(data: Path, truth_name: str, ref_name: str, label: str, frames=None, ref_frames=None) -> Pair:
    truth_clip, ref_clip = read_bvh(data / truth_name), read_bvh(data / ref_name)
    char = character_model(truth_clip)[0]
    timings = {}
    start = time.perf_counter()
    qref = retarget(ref_clip.to_motion(), character_model(ref_clip)[0], char).q
    timings["retarget"] = time.perf_counter() - start
    world_pos = truth_clip.to_motion().world()[1]
    start = time.perf_counter()
    q_truth = retarget(truth_clip.to_motion(), char, char).q  # link directions of the truth, model DOF
    timings["oracle"] = time.perf_counter() - start
    if frames is None:
        hands = world_pos[:, [char.joint["left_hand"], char.joint["right_hand"]], 1].mean(1)
        frames = phase_frames(hands)
    keys = [Keyframe(f, {e: Target(world_pos[f, char.joint[e]].copy()) for e in EFFECTORS}) for f in frames]
    if ref_frames is None:
        ref_frames = suggest_reference_frames(char, qref, keys)
    for k, r in zip(keys, ref_frames, strict=True):
        k.reference_frame = int(r)
    return Pair(label, char, world_pos, q_truth, qref, keys, list(frames), list(ref_frames), timings)


def effector_mm(char, q: np.ndarray, keys) -> np.ndarray:
    _, pos = char.forward(q)
    return np.array([[np.linalg.norm(pos[t, char.joint[e]] - k.targets[e].position) * METRES_PER_UNIT * 1000
                      for e in EFFECTORS] for t, k in enumerate(keys)])


def com_inside(char, q: np.ndarray, keys) -> list[bool]:
    return [bool(support_margins(char, q[t][None], k)[0] > 0) for t, k in enumerate(keys)]


def reference_copy(pair: Pair) -> Row:
    """(a): the reference pose at the matched frame, placed, limbs by IK, refined."""
    char, tol = pair.char, Options().tolerance_m / METRES_PER_UNIT
    start = time.perf_counter()
    out = []
    for key in pair.keys:
        body = SimplifiedBody(char)
        q = body.place(pair.qref[key.reference_frame], key)
        c = body.candidates(q[None], key, swivels=1)
        q = c.pose(0, dict.fromkeys(LIMBS, 0), body)
        out.append(refine(char, q, key, tolerance=tol).q)
    q = np.stack(out)
    seconds = time.perf_counter() - start
    return Row("(a) reference copy", q, seconds, effector_mm(char, q, pair.keys), com_inside(char, q, pair.keys))


def generate(pair: Pair, name: str, options: Options, use_reference: bool = True, note: str = "") -> Row:
    start = time.perf_counter()
    result = Generator(pair.char, pair.keys, pair.qref if use_reference else None, options).run()
    seconds = time.perf_counter() - start
    mm = np.array([[k["effector_error_mm"][e] for e in EFFECTORS] for k in result.report["keyframes"]])
    inside = [bool(k["com_inside_support"]) for k in result.report["keyframes"]]
    return Row(name, result.keyframe_q, seconds, mm, inside, note)


def oracle(pair: Pair) -> Row:
    q = pair.q_truth[pair.frames]
    return Row("oracle (truth retargeted)", q, pair.timings["oracle"], effector_mm(pair.char, q, pair.keys),
               com_inside(pair.char, q, pair.keys), "time = retargeting the whole clip onto its own model")


def mpjpe_cm(pair: Pair, q: np.ndarray) -> float:
    return float(per_keyframe_cm(pair, q).mean())


def per_keyframe_cm(pair: Pair, q: np.ndarray) -> np.ndarray:
    """(T,) MPJPE of each keyframe (cm): the mean distance of the non-end-site joints to the truth's."""
    _, pos = pair.char.forward(q)
    body = ~np.asarray(pair.char.skeleton.end_site, bool)
    return np.linalg.norm(pos - pair.truth_pos[pair.frames], axis=-1)[:, body].mean(1) * CM_PER_UNIT


def angle_deg(pair: Pair, q: np.ndarray) -> float:
    d = q[:, 3:] - pair.q_truth[pair.frames][:, 3:]
    return float(np.degrees(np.abs((d + np.pi) % (2 * np.pi) - np.pi)).mean())


def double_support(pair: Pair) -> list[bool]:
    return [len(planted_feet(pair.char, k)) == 2 for k in pair.keys]


def metrics(pair: Pair, row: Row) -> dict:
    ds = double_support(pair)
    inside_ds = [i for i, d in zip(row.com_inside, ds, strict=True) if d]
    return {"name": row.name, "eff_max": float(row.effector_mm.max()), "eff_mean": float(row.effector_mm.mean()),
            "mpjpe": mpjpe_cm(pair, row.q), "angle": angle_deg(pair, row.q),
            "com": f"{sum(row.com_inside)}/{len(row.com_inside)}",
            "com_ds": f"{sum(inside_ds)}/{len(inside_ds)}",
            "com_out": [k.frame for k, i in zip(pair.keys, row.com_inside, strict=True) if not i],
            "seconds": row.seconds, "note": row.note}


HEADER = ("| method | effector max mm | effector mean mm | MPJPE cm | joint-angle err ° | CoM inside (all) | "
          "CoM inside (double support) | time s |\n|---|---|---|---|---|---|---|---|")


def table_line(m: dict) -> str:
    return (f"| {m['name']} | {m['eff_max']:.3f} | {m['eff_mean']:.3f} | {m['mpjpe']:.2f} | {m['angle']:.2f} | "
            f"{m['com']} | {m['com_ds']} | {m['seconds']:.3f} |")


def options(sigma=SIGMA_C, mu="estimated", **settings) -> Options:
    """The paper's reward unless told otherwise: no absolute-posture term (the product's default has one)."""
    settings = {"posture_weight": 0.0, **settings}
    return Options(mu=mu, sigma=sigma, sigma_c=SIGMA_C, metres_per_unit=METRES_PER_UNIT,
                   settings=Settings(**settings))


def describe(opt: Options) -> str:
    default = Settings(posture_weight=0.0)
    changed = {k: v for k, v in vars(opt.settings).items() if getattr(default, k) != v}
    sigma = "σ estimated (mean σ_c)" if opt.sigma == "estimated" else f"σ = {float(opt.sigma):g}"
    return ", ".join([f"μ {opt.mu}", sigma] + [f"{k}={v}" for k, v in changed.items()])


def variants_for_d(pair: Pair) -> tuple[list, dict]:
    """Documented variants tried for (d), each a (label, Options); returns rows with metrics."""
    tried = []

    def run(label, opt):
        row = generate(pair, label, opt)
        m = metrics(pair, row)
        tried.append((label, opt, row, m))
        return m

    run("σ = σ_c (= (c))", options())
    run("σ estimated", options(sigma="estimated"))
    for sigma in (0.15, 0.4, 0.6):
        run(f"σ = {sigma:g}", options(sigma=sigma))
    for w in (2.0, 5.0, 10.0, 20.0, 50.0, 100.0):
        run(f"posture_weight {w:g}", options(posture_weight=w))
    for w in (20.0, 100.0):
        run(f"posture_weight {w:g}, posture_sigma 0.25", options(posture_weight=w, posture_sigma=0.25))
    run("more candidates (upper 64, swivels 13)", options(upper=64, swivels=13))
    # combine the best posture weight with the other ideas
    posture = [t for t in tried if t[0].startswith("posture_weight") and "sigma" not in t[0]]
    best_w = min(posture, key=lambda t: t[3]["mpjpe"])[1].settings.posture_weight
    run(f"posture_weight {best_w:g} + σ estimated", options(sigma="estimated", posture_weight=best_w))
    for sigma in (0.4, 0.6):
        run(f"posture_weight {best_w:g} + σ = {sigma:g}", options(sigma=sigma, posture_weight=best_w))
    run(f"posture_weight {best_w:g} + more candidates", options(posture_weight=best_w, upper=64, swivels=13))
    return tried


def figure(pair: Pair, rows: list, labels: list, path: Path) -> None:
    sk = pair.char.skeleton
    parents, side = np.asarray(sk.parents), sides_from_names(sk.names)

    def cell(pos, key):
        return {"positions": pos, "parents": parents, "side": side, "ground": 0.0,
                "targets": np.array([key.targets[e].position for e in EFFECTORS])}

    cells = []
    for row in rows:
        _, pos = pair.char.forward(row.q)
        cells.append([cell(pos[t], k) for t, k in enumerate(pair.keys)])
    cells.append([cell(pair.truth_pos[f], k) for f, k in zip(pair.frames, pair.keys, strict=True)])
    cols = [f"{i + 1} F{f}" for i, f in enumerate(pair.frames)]
    render_grid(cells, path, row_labels=labels + ["truth"], col_labels=cols, view="auto", center="column",
                cell_size=(200, 250))


def evaluate_pair(pair: Pair, d_options: Options | None):
    """Rows (a), (b), (c), [(d)], oracle with metrics; d_options None = choose (d) here."""
    a = reference_copy(pair)
    b = generate(pair, "(b) μ = 0", options(mu="zero"), use_reference=False)
    c = generate(pair, "(c) μ estimated, σ_c", options())
    tried = []
    if d_options is None:
        tried = variants_for_d(pair)
        fast = [t for t in tried if t[3]["seconds"] < TIME_BUDGET] or tried
        _, d_options, _, _ = min(fast, key=lambda t: t[3]["mpjpe"])
    d = generate(pair, "(d) our best", d_options, note=describe(d_options))
    rows = [a, b, c, d, oracle(pair)]
    return rows, [metrics(pair, r) for r in rows], d_options, tried


def pair_section(pair: Pair, ms: list) -> list[str]:
    lines = [f"### {pair.label}", "",
             "Keyframes (truth frame → reference frame): "
             + ", ".join(f"{p} {f}→{r}" for p, f, r in zip(PHASES, pair.frames, pair.ref_frames, strict=True)),
             (f"Double-support keyframes: {sum(double_support(pair))}/{len(pair.keys)}. "
             f"Retarget of the reference: {pair.timings['retarget']:.3f} s (not in the methods' times)."), "",
             HEADER, *[table_line(m) for m in ms], ""]
    return lines


def checks(ms: list) -> list[str]:
    by = {m["name"][:3]: m for m in ms}
    a, b, c, d = by["(a)"], by["(b)"], by["(c)"], by["(d)"]
    gain = 1 - c["mpjpe"] / b["mpjpe"]
    out = [f"- (c) MPJPE {gain * 100:.1f} % below (b) (target ≥ 25 %): {'PASS' if gain >= 0.25 else 'FAIL'}",
           f"- (d) MPJPE {d['mpjpe']:.2f} below (a) {a['mpjpe']:.2f}, (b) {b['mpjpe']:.2f}, (c) {c['mpjpe']:.2f}: "
           + ("PASS" if d["mpjpe"] < min(a["mpjpe"], b["mpjpe"], c["mpjpe"]) else
              ("TIE with (c) (same variant)" if d["mpjpe"] <= c["mpjpe"] and d["mpjpe"] < min(a["mpjpe"], b["mpjpe"])
               else "FAIL"))]
    for m in (a, b, c, d):
        n, total = (int(x) for x in m["com_ds"].split("/"))
        out.append(f"- {m['name']}: CoM inside support at {n}/{total} double-support keyframes: "
                   f"{'PASS' if n == total else 'FAIL'}"
                   + (f" (outside at truth frames {m['com_out']})" if m["com_out"] else ""))
    for m in (b, c, d):
        out.append(f"- {m['name']}: 7 keyframes generated in {m['seconds']:.3f} s (target < 1 s): "
                   f"{'PASS' if m['seconds'] < 1 else 'FAIL'}")
    return out


SEEDS = range(6)


def seed_robustness(pairs: list, d_options: Options) -> list[str]:
    """MPJPE of (c) and (d) over the search's random seeds (``Settings.seed``: the Sobol samples of the
    upper candidates), per pair: a single seed's number moves by a few millimetres with any detail."""
    lines = ["## Over the random seed", "",
             (f"MPJPE (cm) over `Settings.seed` = {SEEDS.start}..{SEEDS.stop - 1} (the upper candidates' Sobol "
             "samples); (a) has no random part."), "",
             "| pair | method | mean | min | max | per seed |", "|---|---|---|---|---|---|"]
    for pair in pairs:
        for name, opt in (("(c) μ estimated, σ_c", options()), ("(d) our best", d_options)):
            values = [mpjpe_cm(pair, generate(pair, name, replace(opt, settings=replace(opt.settings, seed=s))).q)
                      for s in SEEDS]
            lines.append(f"| {pair.label.split(':')[0]} | {name} | {np.mean(values):.2f} | {min(values):.2f} | "
                         f"{max(values):.2f} | {', '.join(f'{v:.2f}' for v in values)} |")
    return lines + [""]


def phase_sensitivity(pairs: list, d_options: Options, draws: int = 12, seeds: range = range(3)) -> list[str]:
    """MPJPE of (d) when each keyframe's reference frame moves by a random -2..+2 frames (the phase
    uncertainty ``RewardConfig.jitter`` assumes of a frame picked by eye), for each of ``seeds``, per
    pair: how much of a pair's number is the choice of reference frames within that uncertainty and
    the search's samples, and its mean with the standard error (one run is one draw of these).
    ``pairs``: (pair, (d)'s MPJPE at its own frames)."""
    jitter = RewardConfig().jitter
    lines = ["## Over the reference frames' phase and the seed", "",
             (f"MPJPE (cm) of (d) with each reference frame (the development pair's given, the second pair's "
              f"suggested) moved by a random integer in [-{jitter}, {jitter}] frames ({draws} draws, numpy "
              f"seed 1), each at search seeds {seeds.start}..{seeds.stop - 1}; mean ± standard error over "
              "the runs."), "",
             "| pair | reference frames | MPJPE there | runs | mean ± s.e. | min | max |",
             "|---|---|---|---|---|---|---|"]
    rng = np.random.default_rng(1)
    for pair, base in pairs:
        values = []
        for _ in range(draws):
            frames = [int(np.clip(f + rng.integers(-jitter, jitter + 1), 0, len(pair.qref) - 1))
                      for f in pair.ref_frames]
            frames = np.maximum.accumulate(frames).tolist()  # the frames keep the keyframes' order
            keys = [replace(k, reference_frame=f) for k, f in zip(pair.keys, frames, strict=True)]
            for seed in seeds:
                opt = replace(d_options, settings=replace(d_options.settings, seed=seed))
                values.append(mpjpe_cm(pair, generate(replace(pair, keys=keys, ref_frames=frames), "(d)", opt).q))
        v = np.array(values)
        lines.append(f"| {pair.label.split(':')[0]} | {pair.ref_frames} | {base:.2f} | {len(v)} | "
                     f"{v.mean():.2f} ± {v.std(ddof=1) / np.sqrt(len(v)):.2f} | {v.min():.2f} | {v.max():.2f} |")
    return lines + [""]


def second_pair_by_keyframe(data: Path, pair: Pair, d_options: Options) -> list[str]:
    """(d) on the second pair keyframe by keyframe, at the suggested reference frames and at the
    reference's own phase frames (``phase_frames`` of its wrists, the definition the truth's keyframes
    come from): how much of the pair's number is one keyframe's style and how much the frames."""
    ref_clip = read_bvh(data / REFERENCE)
    ref_model = character_model(ref_clip)[0]
    hands = ref_clip.to_motion().world()[1][:, [ref_model.joint["left_hand"], ref_model.joint["right_hand"]], 1]
    phase = phase_frames(hands.mean(1))
    lines = ["## Second pair, keyframe by keyframe", "",
             ("(d)'s MPJPE (cm) at each keyframe of the second pair, with the reference frames suggested "
              "(as in its table) and with the reference's own phase frames (`phase_frames` of 115_02's "
              "wrists, the definition the truth's keyframes come from, no tuning). At the lowest keyframe the "
              "truth bends its knees and the reference its waist: the pose learnt from the reference bends "
              "the waist: the style comes from the reference, by design."), "",
             "| reference frames | " + " | ".join(PHASES) + " | mean |", "|---|" + "---|" * (len(PHASES) + 1)]
    for label, frames in (("suggested", pair.ref_frames), ("the reference's phase frames", phase)):
        keys = [replace(k, reference_frame=int(f)) for k, f in zip(pair.keys, frames, strict=True)]
        e = per_keyframe_cm(pair, generate(replace(pair, keys=keys, ref_frames=list(frames)), "(d)", d_options).q)
        lines.append(f"| {label} {list(map(int, frames))} | " + " | ".join(f"{v:.2f}" for v in e)
                     + f" | {e.mean():.2f} |")
    return lines + [""]


def code_version() -> str:
    """The commit the measurements ran on, and whether core/ had uncommitted changes."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return "?"
    dirty = git("status", "--porcelain", "--", "core")
    return f"commit {git('rev-parse', '--short', 'HEAD')}" + (
        f", core/ with uncommitted changes ({', '.join(x.split()[-1] for x in dirty.splitlines())})" if dirty else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--out", type=Path, default=REPO / "results")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    dev = load_pair(args.data, TRUTH, REFERENCE, "Development pair: character/truth 115_10, reference 115_02",
                    DEV_TRUTH_FRAMES, DEV_REFERENCE_FRAMES)
    # warm-up (first-call imports and caches), not timed
    Generator(dev.char, dev.keys[:2], dev.qref, options(upper=4, swivels=3)).run()

    rows, ms, d_options, tried = evaluate_pair(dev, None)
    second = load_pair(args.data, SECOND, REFERENCE, "Second pair: character/truth 115_06 (bend knees), "
                       "reference 115_02 (bend waist)")
    _, ms2, _, _ = evaluate_pair(second, d_options)

    fig_rows = [rows[0], rows[1], rows[2]]
    labels = ["(a) reference", "(b) μ = 0", "(c) estimated"]
    if describe(d_options) != describe(options()):
        fig_rows.append(rows[3])
        labels.append("(d) our best")
    figure(dev, fig_rows, labels, args.out / "fig3.png")

    lines = ["# Evaluation: keyframe poses vs held-out mocap", "",
             ("Generated by `python scripts/evaluate.py` (one process, OMP/OPENBLAS/MKL_NUM_THREADS=1). "
             "Targets: the truth's wrists and ankles at each keyframe (positions only). "
             f"Code: {code_version()}."), "",
             "Settings: " + f"σ_c = {SIGMA_C} rad (Options.sigma_c default); tolerance "
             f"{Options().tolerance_m * 1000:g} mm; search defaults {vars(Settings())}. "
             "MPJPE: mean over keyframes and the skeleton's non-end-site joints (31) of the distance to the "
             "truth's joints, cm (× 5.6444 per unit). Joint-angle error: mean |wrap(q − q_truth)| over the "
             "angle DOF (model DOF 3:), degrees, q_truth = the oracle. CoM inside: `support_margins > 0` "
             "(the generator's report for (b)–(d)). Time: wall clock of the method alone "
             "(Generator construction + run, or place + IK + refine for (a)), after one untimed warm-up.", "",
             (f"(d) = {describe(d_options)} — the lowest MPJPE among the variants below that keep the "
             f"< {TIME_BUDGET:g} s budget for 7 keyframes, **tuned on the development pair**; the second pair "
             "checks whether it generalises."), "",
             *pair_section(dev, ms), "Checks against the targets (development pair):", "", *checks(ms), "",
             "### Variants tried for (d) (development pair)", "",
             "| variant | effector max mm | MPJPE cm | joint-angle err ° | CoM inside (double support) | time s |",
             "|---|---|---|---|---|---|",
             *[f"| {label} | {m['eff_max']:.3f} | {m['mpjpe']:.2f} | {m['angle']:.2f} | {m['com_ds']} | "
               f"{m['seconds']:.3f} |" for label, _, _, m in tried], "",
             *pair_section(second, ms2), "Checks (second pair):", "", *checks(ms2), "",
             *seed_robustness([dev, second], d_options),
             *phase_sensitivity([(dev, ms[3]["mpjpe"]), (second, ms2[3]["mpjpe"])], d_options),
             *second_pair_by_keyframe(args.data, second, d_options),
             "## Figure", "",
             "![Fig. 3](fig3.png)", "",
             "`fig3.png`: stick figures at each keyframe of the development pair seen from the character's "
             "right (view='auto'); rows " + ", ".join(labels) + ", truth (the mocap itself); orange dots are "
             "the targets; right side red, left blue.", ""]
    text = "\n".join(lines)
    (args.out / "evaluation.md").write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
