"""Drag soak in real bpy (issue 9, items 4 and 6): random drags, each followed by Regenerate.

On Rigify's human metarig and on a Rigify-generated (FK) rig, both built as
the tests build them (``tests/rigs.py``: the metarig's blocking at frames 1,
15, 30; CMU 115_02 as the reference), the operators run as a user would:
Auto Map -> Import Reference -> Setup Targets -> Generate, then ``--drags``
times: one random target empty (random effector and keyframe) is moved by a
random 0–20 cm (real metres, uniform length, uniform direction) at its
keyframe, not keyed, and Regenerate is called. A target further than
``HOME_M`` from where Setup Targets put it starts again from there (so the
walk stays near the rig's reach; targets out of reach still happen, and are
baked at their closest reach).

Counted per rig:

- exceptions: any exception out of the operator (a bug);
- false refusals: Regenerate cancelled (every target is either met or baked at
  its closest reach, so no drag is a reason to cancel);
- within 1 mm: the successes whose every target is met within 1 mm as
  measured in Blender on the deforming bones (``controls.measure_keyframes``,
  the report's measured error), a target the core reports out of reach within
  1 mm of the core's closest reach;
- equal to fresh: the successes whose keyframe poses equal a fresh
  ``Generator`` on the same problem (read again from the scene, run under the
  solver's BLAS thread limit, as the regenerate was) within 1 mm on every
  joint (core FK, real mm). Unpinned, BLAS's own threads change the last bits,
  and a closest reach, flat along the postures that reach equally close, may
  then end elsewhere (measured: 7.9 mm apart, the same miss to 1e-4 mm).

Writes the table between ``<!-- drag-soak:begin -->`` and
``<!-- drag-soak:end -->`` in ``results/reliability.md`` (the rest of the file
is kept; the file is made with a ``# Reliability`` heading if missing).

    .venv/bin/python scripts/soak_drags.py [--drags 1000] [--seed 0] [--rigs metarig rigify]
        [--minutes M] [--data ../shared/data/cmu] [--out results/reliability.md] [--no-write]

``--minutes`` stops each rig's drags early (the table gives the drags done).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import sys
import tempfile
import time
import traceback
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REFERENCE = "cmu_115_02_pickup_box_bend_waist_30fps.bvh"
EFFECTORS = ("left_hand", "right_hand", "left_foot", "right_foot")
MAX_DRAG_M = 0.20   # metres: the largest drag
HOME_M = 0.30       # metres: a target further than this from its set-up position starts again from there
TOLERANCE_MM = 1.0
BEGIN, END = "<!-- drag-soak:begin -->", "<!-- drag-soak:end -->"


def _package(name: str, folder: Path):
    """Import ``folder`` as package ``name`` (the checkout as ``datapose``, like tests/conftest.py; the
    tests folder, which has no ``__init__.py``, as ``tests``, so ``tests/rigs.py`` imports)."""
    if name in sys.modules:
        return sys.modules[name]
    init = folder / "__init__.py"
    if not init.exists():
        module = types.ModuleType(name)
        module.__path__ = [str(folder)]
        sys.modules[name] = module
        return module
    spec = importlib.util.spec_from_file_location(name, init, submodule_search_locations=[str(folder)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@dataclass
class Counts:
    drags: int = 0
    exceptions: int = 0
    false_refusals: int = 0
    successes: int = 0
    within_1mm: int = 0
    equal_fresh: int = 0
    out_of_reach: int = 0          # successes with a target baked at its closest reach
    worst_measured_mm: float = 0.0  # the largest measured miss of a target within reach
    worst_fresh_mm: float = 0.0     # the largest joint distance from a fresh generate
    seconds: float = 0.0
    notes: list = field(default_factory=list)

    def summary(self) -> str:
        return (f"{self.drags} drags: {self.exceptions} exceptions, {self.false_refusals} false refusals, "
                f"{self.within_1mm}/{self.successes} within 1 mm, {self.equal_fresh}/{self.successes} equal to "
                f"fresh (worst {self.worst_fresh_mm:.4f} mm)")


@contextlib.contextmanager
def blender_session(prefix: str):
    """Real bpy with DataPose registered (the checkout as package ``datapose``), in a throw-away user
    resources folder; yields ``bpy``."""
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix=prefix))
    sys.path.insert(0, str(REPO))
    import bpy

    datapose = _package("datapose", REPO)
    _package("tests", REPO / "tests")
    datapose.register()
    try:
        yield bpy
    finally:
        datapose.unregister()


def build(bpy, kind: str):
    """The rig, active and blocked as in the tests (``tests/rigs.py``)."""
    import addon_utils

    rigs = __import__("tests.rigs", fromlist=["rigs"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    ob = bpy.context.object
    if kind == "metarig":
        rigs.metarig_blocking(bpy, ob)
        return ob
    return rigs.rigify_generated(bpy, ob, ik=False)


def prepare(bpy, operators, ob, data: Path) -> None:
    """Auto Map -> Import Reference -> Setup Targets -> Generate, each must finish."""
    for op, kw in ((bpy.ops.datapose.auto_map, {}),
                   (bpy.ops.datapose.import_reference, {"filepath": str(data / REFERENCE)}),
                   (bpy.ops.datapose.setup_targets, {}), (bpy.ops.datapose.generate, {})):
        operators.REPORTS.clear()
        result = op(**kw)
        if result != {'FINISHED'}:
            raise RuntimeError(f"{op.idname()} did not finish: {result} {operators.REPORTS}")
        bpy.context.view_layer.objects.active = ob


def measured_ok(bpy, ob, problem, result, controls) -> tuple[bool, float]:
    """Whether every target is met within 1 mm in Blender (an out-of-reach one within 1 mm of the core's
    closest reach), and the largest measured miss of a target within reach (mm)."""
    measured = controls.measure_keyframes(bpy.context.scene, bpy.context.view_layer, ob, problem.mapping,
                                          problem.keyframes, metres_per_unit=problem.options.metres_per_unit,
                                          above=problem.above)
    ok, worst = True, 0.0
    for rig, entry in zip(measured, result.report["keyframes"], strict=True):
        for e, mm in rig.items():
            if e in entry["out_of_reach_mm"]:
                ok &= mm <= entry["effector_error_mm"][e] + TOLERANCE_MM
            else:
                ok &= mm <= TOLERANCE_MM
                worst = max(worst, mm)
    return ok, worst


def fresh_distance_mm(problem, result, pipeline) -> float:
    """The largest joint distance (real mm, core FK) between ``result``'s keyframe poses and a fresh
    Generator's on ``problem``."""
    fresh = pipeline.Generator(problem.model, problem.keyframes, problem.reference_q, problem.options).run()
    _, a = problem.model.forward(result.keyframe_q)
    _, b = problem.model.forward(fresh.keyframe_q)
    return float(np.linalg.norm(a - b, axis=-1).max() * problem.options.metres_per_unit * 1000.0)


def soak(bpy, ob, drags: int, seed: int, data: Path, label: str = "", minutes: float | None = None) -> Counts:
    """Prepare the blocked rig ``ob`` (``prepare``), then ``drags`` random drags, each with Regenerate
    (fewer if ``minutes`` run out first); the counts (``label``: the progress lines' name). DataPose
    must be registered."""
    operators = sys.modules["datapose.blender_addon.operators"]
    solver = sys.modules["datapose.blender_addon.solver"]
    problem_mod = sys.modules["datapose.blender_addon.problem"]
    controls = sys.modules["datapose.blender_addon.controls"]
    pipeline = sys.modules["datapose.core.pipeline"]
    prepare(bpy, operators, ob, data)
    scene, props = bpy.context.scene, ob.datapose
    units = scene.unit_settings.scale_length  # metres per Blender unit
    frames = [k.frame for k in props.keyframes]
    home = {}
    for f in frames:
        scene.frame_set(f)
        for e in EFFECTORS:
            home[f, e] = np.array(getattr(props, e).matrix_world.translation)
    rng = np.random.default_rng(seed)
    counts, start = Counts(), time.perf_counter()
    for i in range(drags):
        if minutes is not None and time.perf_counter() - start > 60.0 * minutes:
            break
        f, e = frames[int(rng.integers(len(frames)))], EFFECTORS[int(rng.integers(len(EFFECTORS)))]
        d = rng.normal(size=3)
        d *= rng.uniform(0.0, MAX_DRAG_M) / np.linalg.norm(d) / units
        scene.frame_set(f)
        empty = getattr(props, e)
        new = np.array(empty.matrix_world.translation) + d
        if np.linalg.norm(new - home[f, e]) * units > HOME_M:
            new = home[f, e] + d
        empty.location = new  # the empties are unparented: location is world
        bpy.context.view_layer.update()
        counts.drags += 1
        operators.REPORTS.clear()
        try:
            result = bpy.ops.datapose.regenerate()
        except RuntimeError as err:  # an ERROR report: a refusal
            result = err
        except Exception:  # noqa: BLE001  (any other exception is a bug: counted, the soak goes on)
            counts.exceptions += 1
            counts.notes.append(f"drag {i}: {traceback.format_exc(limit=3)}")
            continue
        if result != {'FINISHED'}:
            counts.false_refusals += 1
            counts.notes.append(f"drag {i} ({e} at {f}): {result}: {operators.REPORTS[-3:]}")
            continue
        core_result = solver.CACHE[ob.name].result
        counts.successes += 1
        counts.out_of_reach += any(k["out_of_reach_mm"] for k in core_result.report["keyframes"])
        problem = problem_mod.read_problem(bpy.context, ob)
        ok, worst = measured_ok(bpy, ob, problem, core_result, controls)
        counts.within_1mm += ok
        counts.worst_measured_mm = max(counts.worst_measured_mm, worst)
        with solver.blas_limit(solver.solver_threads(bpy.context)):  # as the regenerate ran (bit for bit)
            dist = fresh_distance_mm(problem, core_result, pipeline)
        counts.equal_fresh += dist <= TOLERANCE_MM
        counts.worst_fresh_mm = max(counts.worst_fresh_mm, dist)
        if dist > TOLERANCE_MM or not ok:
            counts.notes.append(f"drag {i} ({e} at {f}): fresh {dist:.2f} mm, measured ok {ok}")
        if (i + 1) % 50 == 0:
            print(f"{label}: {counts.summary()}", flush=True)
    counts.seconds = time.perf_counter() - start
    return counts


def row(kind: str, c: Counts) -> str:
    return (f"| {kind} | {c.drags} | {c.exceptions} | {c.false_refusals} | {c.successes} | {c.within_1mm} "
            f"| {c.equal_fresh} | {c.out_of_reach} | {c.worst_measured_mm:.3f} mm | {c.worst_fresh_mm:.3f} mm "
            f"| {c.seconds:.0f} s |")


def table(rows: list[str], seed: int) -> str:
    lines = [BEGIN, "## Drags in real bpy (`scripts/soak_drags.py`)", "",
             (f"Random drags per rig (seed {seed}; random effector and keyframe, 0–{MAX_DRAG_M * 100:.0f} cm, "
              f"restarting from the set-up position beyond {HOME_M * 100:.0f} cm), Regenerate after each; "
              "bpy 5.0.1. Within 1 mm: measured in Blender on the deforming bones (a target out of reach: "
              "within 1 mm of the core's closest reach). Equal to fresh: every joint within 1 mm of a fresh "
              "Generator on the same targets, under the same BLAS thread limit."), "",
             ("| rig | drags | exceptions | false refusals | successes | within 1 mm | equal to fresh | "
              "with a target out of reach | worst miss within reach | worst distance from fresh | time |"),
             "|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    return "\n".join([*lines, END])


def write_section(path: Path, results: dict[str, Counts], seed: int) -> str:
    """Replace the drag-soak section of ``path`` (made with a ``# Reliability`` heading if missing): the
    rows of ``results``, and those of other rigs already there (a run per rig keeps the others').
    Returns the section."""
    text = path.read_text(encoding="utf-8") if path.exists() else "# Reliability\n"
    head, old, tail = text, "", ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        old, tail = rest.split(END, 1)
    kept = [line for line in old.splitlines() if line.startswith("| ") and not line.startswith(("| rig ", "|---"))
            and line.split("|")[1].strip() not in results]
    section = table([*kept, *(row(k, c) for k, c in results.items())], seed)
    if not old and not tail:
        head = text.rstrip("\n") + "\n\n"
        tail = "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + section + tail, encoding="utf-8")
    return section


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drags", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rigs", nargs="+", default=["metarig", "rigify"], choices=["metarig", "rigify"])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "reliability.md")
    parser.add_argument("--minutes", type=float, default=None, help="stop each rig's drags after this long")
    parser.add_argument("--no-write", action="store_true", help="print the table only")
    args = parser.parse_args()
    with blender_session("datapose_soak_") as bpy:
        results = {}
        for kind in args.rigs:
            results[kind] = soak(bpy, build(bpy, kind), args.drags, args.seed, args.data, kind, args.minutes)
            for note in results[kind].notes[:20]:
                print(note)
    if args.no_write:
        print(table([row(k, c) for k, c in results.items()], args.seed))
    else:
        print(write_section(args.out, results, args.seed))


if __name__ == "__main__":
    main()
