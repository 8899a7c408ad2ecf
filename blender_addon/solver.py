"""Generate, regenerate and browse alternatives, with the live solver cache.

Contract: reads the problem (``problem.read_problem``), runs the core and
bakes (``bake.bake``); the cache maps an armature object's name to the
``Generator`` of its last run, re-used while the problem's fingerprint is
unchanged (``regenerate`` then re-learns only what the moved targets
touch, and equals a generate from scratch). A target the whole body cannot
reach is no error: the closest reach is baked, the keyframe marked and each
such target reported as a WARNING. A regenerate that fails leaves no cache
behind (the next one generates from scratch), and an entry is used only for
the very object it was made for (``session_uid``: not after a file load).
Every entry point solves with BLAS limited to the add-on preference's
thread count (``blas_limit``; one thread unless the user asks otherwise).
"""

from __future__ import annotations

import functools
import time
from contextlib import nullcontext
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.config import ADDON
from ..core.hierarchy import SimplifiedBody
from ..core.pipeline import Generator, Result
from ..core.reference import misfits as core_misfits
from ..core.reference import shared_frames as core_shared_frames
from ..core.reference import suggest_reference_frames as core_suggest
from . import convert
from .bake import bake
from .controls import constraint_cause, deforming_bone, measure_keyframes
from .problem import (
    NO_REFERENCE,
    DataPoseError,
    Problem,
    no_report,
    read_problem,
    require_armature,
    require_bakeable,
    time_refusal,
)


@dataclass
class CacheEntry:
    fingerprint: tuple
    generator: Generator
    problem: Problem
    result: Result  # the last result baked
    session_uid: int  # the object's (Blender gives new ones on file load)
    controls: dict = field(default_factory=dict)  # a generated rig's control poses by pose (bake.bake)
    previewed: tuple = ()  # the moves the last live preview baked (``preview``)
    every_frame: bool = False  # ``bake_every_frame`` as the last result was baked
    aims: dict = field(default_factory=dict)  # (keyframe, effector) -> where the bake aimed it (``_follow_the_rig``)


#: armature object name -> CacheEntry (the live solver state)
CACHE: dict[str, CacheEntry] = {}

#: BLAS threads when the add-on's preferences are not there (the package registered without
#: ``addon_utils``, as in tests): the preference's default
DEFAULT_THREADS = 1


def solver_threads(context) -> int:
    """The add-on preference ``solver_threads`` (0: the BLAS library's own setting)."""
    from .props import ADDON

    addon = context.preferences.addons.get(ADDON)
    return addon.preferences.solver_threads if addon is not None and addon.preferences else DEFAULT_THREADS


def blas_limit(threads: int):
    """A context limiting numpy's and scipy's BLAS to ``threads`` (restored on exit; 0: no limit).

    The core's matrices are small (a few hundred rows), so BLAS threads only add synchronisation:
    issue 10 measured the CLI's refine at 133-449 ms with 2 OpenBLAS threads against 77-85 ms with
    one, another process on the second core. Uses threadpoolctl (bundled with the extension);
    without it, no limit.
    """
    controller = _controller() if threads > 0 else None
    return nullcontext() if controller is None else controller.limit(limits=threads, user_api="blas")


@functools.cache
def _controller():
    """threadpoolctl's controller of the loaded BLAS libraries (made once: ~1.5 ms), None without it."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController()


def _limited(fn):
    """Run a solver entry point ``fn(context, obj, ...)`` under ``blas_limit(solver_threads(context))``,
    the other objects' unkeyed edits kept through its frame changes (``convert.unkeyed_edits_kept``), the
    armature enabled meanwhile when it is disabled in viewports (``convert.enabled_while_read``)."""
    @functools.wraps(fn)
    def run(context, obj, *args, **kwargs):
        with (blas_limit(solver_threads(context)), convert.unkeyed_edits_kept(context.scene, skip=obj),
              convert.enabled_while_read(convert.disabled_objects(
                  [obj], frames=[k.frame for k in obj.datapose.keyframes], scene_read_only=False, why="pose it",
                  to="generate with it"))):
            return fn(context, obj, *args, **kwargs)
    return run


@_limited
def generate(context, obj, *, report=no_report, progress=None) -> Result:
    """Read the targets, run the core and bake a new action. Raises DataPoseError on bad input."""
    step = progress or _no_progress
    start = time.perf_counter()
    step(0, "DataPose: reading targets and reference")
    _warn_off_keyframe(context, obj, report)
    return _generate(context, obj, _read_keyed(context, obj), start, report, step)


def _no_progress(step: int, text: str) -> None:
    pass


def _generate(context, obj, problem: Problem, start: float, report, step) -> Result:
    """Run the core on ``problem`` from scratch and bake: generate's work once the setup is read."""
    step(1, "DataPose: learning the objective from the reference")
    generator = Generator(problem.model, problem.keyframes, problem.reference_q, problem.options)
    step(2, "DataPose: searching keyframe postures")
    result = generator.run()
    CACHE.pop(obj.name, None)
    step(3, "DataPose: baking the action")
    _bake_and_cache(context, obj, problem, generator, result, start, report,
                    lambda ms: f"generated {len(problem.keyframes)} keyframes in {ms:.0f} ms")
    return result


def _bake_and_cache(context, obj, problem: Problem, generator: Generator, result: Result, start: float,
                    report, status, remembered: dict | None = None) -> None:
    """The end of a (re)generate: bake, measure the rig, reset the alternatives shown, cache the
    solver, and store and report the time (``status(ms)`` -> the status text). ``remembered``: the
    control poses of the solver's earlier bakes (a regenerate's)."""
    remembered = {} if remembered is None else remembered
    bake(context, obj, problem, result, remembered, report=report)
    aims: dict = {}
    measured = _measure(context, obj, problem, result, report, generator, remembered, aims)
    _gave_way(obj, [(k.frame, k.candidate, k.candidate_count) for k in obj.datapose.keyframes if k.candidate], report)
    for k in obj.datapose.keyframes:
        k.candidate, k.candidate_count = 0, 0
    CACHE[obj.name] = CacheEntry(problem.fingerprint, generator, problem, result, obj.session_uid, remembered,
                                 every_frame=obj.datapose.bake_every_frame, aims=aims)
    ms = (time.perf_counter() - start) * 1000
    obj.datapose.last_time_ms = ms
    obj.datapose.status, obj.datapose.stale = status(ms) + _reach_note(result), False
    report("INFO", f"{obj.name}: {obj.datapose.status}, max effector error {measured:.3f} mm "
                   "(measured on the deforming bones)")
    for note in problem.notes:
        report("WARNING", note)
    _report_warnings(obj, result, report)
    obj.datapose.show_run()


def _gave_way(obj, browsed: list[tuple[int, int, int]], report) -> None:
    """Say which alternatives browsed at keyframes a bake replaces (``browsed``: (frame, alternative index,
    count) each)."""
    for frame, index, count in browsed:
        report("WARNING", f"{obj.name}: keyframe {frame}: the alternative browsed there ({index + 1} of "
                          f"{count}) gave way to the new solution: a (re)generate, or browsing at "
                          "another keyframe, solves every keyframe again (browse again to pick it)")


def _measure(context, obj, problem: Problem, result: Result, report, generator: Generator,
             remembered: dict, aims: dict | None = None) -> float:
    """Measure the baked rig (``controls.measure_keyframes``): each keyframe's error becomes what the
    deforming bones really do (after ``_follow_the_rig``, whose aims go into ``aims``); a bone the rig keeps
    more than ``AddonConfig.rig_tolerance_mm`` off the core's pose is reported with what may cause it.
    Returns the largest error (mm)."""
    follow = {e: (empty, how) for e, empty in obj.datapose.empties().items()
              if (how := convert.pose_follower(empty, obj)) is not None}

    def measure() -> tuple[list, list, list]:
        moved, reached = [], []
        rows = measure_keyframes(context.scene, context.view_layer, obj, problem.mapping, problem.keyframes,
                                 metres_per_unit=problem.options.metres_per_unit, above=problem.above,
                                 followers={e: empty for e, (empty, _) in follow.items()}, moved=moved,
                                 reached=reached)
        return rows, moved, reached

    measured, moved, kept, response = _follow_the_rig(context, obj, problem, result, generator, remembered, measure,
                                                      report)
    if aims is not None:
        aims.update(kept)
    for e in dict.fromkeys(e for _, e, _ in moved):
        (empty, how), (frame, mm) = follow[e], max(((f, mm) for f, m, mm in moved if m == e), key=lambda x: x[1])
        report("WARNING", f"{empty.name} moved {mm:.1f} mm at frame {frame} once the pose was baked ({how}): a "
                          "target that follows the armature's pose moves with every pose, so no pose stays on it; "
                          "parent it to the armature object or another object, not to its bones")
    for k, rig in zip(obj.datapose.keyframes, measured, strict=True):
        k.error_mm = max(rig.values(), default=0.0)
    # a target that moved with the pose is said above: its miss is the target's, not the rig's
    unread: dict[str, list[str]] = {}  # effector -> the limits left unread on its joints, once per effector
    for t, e in _rig_misses(problem, result, measured, moved, out_of_reach=False):
        if e not in unread:
            unread[e] = convert.unread_limits(obj, problem.mapping, problem.model, e)
        unread_note = f"; not read into the body model: the Limit Rotations on {', '.join(unread[e])}" if unread[e] else ""
        k, mm, core = obj.datapose.keyframes[t], measured[t][e], result.report["keyframes"][t]["effector_error_mm"][e]
        bone = deforming_bone(obj, problem.mapping[e])
        aimed = ""
        if (t, e) in response:  # how far the aims went past the target, and how far they moved the bone
            mm_per_unit = problem.options.metres_per_unit * 1000.0
            past, travel, bakes = response[t, e]
            aimed = (f"; aimed up to {past * mm_per_unit:.1f} mm past the target over {bakes} bake"
                     f"{'s' if bakes > 1 else ''}, which moved the bone {travel * mm_per_unit:.1f} mm: this is as "
                     "close as it came")
        report("WARNING", f"{obj.name}: keyframe {k.frame}: {bone} ({e}) is {mm:.2f} mm from its target "
                          f"while the pose solved reaches it within {core:.2f} mm: the rig moves it "
                          f"({constraint_cause(obj, bone)}){unread_note}{aimed}")
    obj.datapose.max_error_mm = max((k.error_mm for k in obj.datapose.keyframes), default=0.0)
    return obj.datapose.max_error_mm


def _not_the_rigs(problem: Problem, result: Result, moved: list, t: int, *, out_of_reach: bool = True) -> set:
    """Keyframe t's effectors whose miss is not the rig's doing: a target that moved with the pose
    (``moved``) and, with ``out_of_reach``, one no body reaches (the core's closest reach)."""
    frame = problem.keyframes[t].frame
    return {e for f, e, _ in moved if f == frame} | (
        set(result.report["keyframes"][t]["out_of_reach_mm"]) if out_of_reach else set())


def _rig_misses(problem: Problem, result: Result, rows: list, moved: list, *,
                out_of_reach: bool = True) -> list[tuple[int, str]]:
    """(keyframe index, effector) where the rig keeps the deforming bone more than
    ``AddonConfig.rig_tolerance_mm`` further from its target than the pose baked (``rows``: measured mm
    per keyframe); not where the target itself moved with the pose (``moved``), nor, with
    ``out_of_reach`` (as :func:`_not_the_rigs`), where no body reaches it."""
    out = []
    for t, (row, entry) in enumerate(zip(rows, result.report["keyframes"], strict=True)):
        skip = _not_the_rigs(problem, result, moved, t, out_of_reach=out_of_reach)
        out += [(t, e) for e, mm in row.items()
                if e not in skip and mm > entry["effector_error_mm"][e] + ADDON.rig_tolerance_mm]
    return out


def _follow_the_rig(context, obj, problem: Problem, result: Result, generator: Generator, remembered: dict,
                    measure, report) -> tuple[list, list, dict, dict]:
    """The measured rows and moved followers (``measure()``'s first two) of the bake kept, its aims
    ((keyframe, effector) -> position) and how the rig answered them ((keyframe, effector) -> (the
    farthest aim past the target, the farthest the bone moved from its first bake, both in the core's
    units; the bakes it was aimed in): what the warning says), after aiming past the targets the rig keeps a bone off
    (``_rig_misses``: a constraint or driver the body model does not read, e.g. a driver turning a spine
    bone, a Copy Rotation from the other arm, a Damped Track at partial influence).

    Such a keyframe's effectors (``_not_the_rigs`` aside; those already met too, as the rig's pull on
    them changes with the others' aims) are aimed past their targets and polished onto the aims
    (``Generator.preview``'s aims: nothing re-learnt, the solver keeps the real targets and the footing), and the keyframes are baked again, up to ``AddonConfig.rig_rounds`` times: a secant (Broyden)
    iteration on where the rig puts the bones against the aims, per keyframe over all its effectors at once
    (a 3n x 3n gain learnt from each round, the identity first, so a rig that passes on half an aim's move
    is aimed twice as far; one gain, not one per effector, as a bone the rig turns, e.g. a chest, moves
    every effector it carries: a per-effector gain took the other hand's pull for its own and overshot);
    after a round that left a keyframe no closer, or missed a target it had met, its step is halved (and
    doubled again, up to a full step, after one that brought it closer), and below
    ``AddonConfig.aim_least_step`` it is left at its best; an aim the body cannot reach (its polish would
    give another target up) halves the step before anything is baked. A keyframe is judged by the misses the rig makes (``_not_the_rigs``
    aside). Each keyframe keeps the aims of its best round (a keyframe's bake depends on its own pose);
    rounds bake the keyframes only (they are what is measured), the last bake every frame when the panel
    asks it.
    What stays off is reported (``_measure``)."""
    rows, moved, reached = measure()
    T = len(problem.keyframes)
    first = reached
    response: dict[tuple[int, str], tuple[float, float, int]] = {}  # (t, e) -> (aim past, bone moved, bakes)

    def judged(t: int, row: dict) -> float:  # the misses the aims can act on
        skip = _not_the_rigs(problem, result, moved, t)
        return max((mm for e, mm in row.items() if e not in skip), default=0.0)

    best = [(judged(t, rows[t]), rows[t], reached[t], {}) for t in range(T)]  # err, row, reached, aims
    gain: dict[int, tuple[tuple, np.ndarray]] = {}  # keyframe -> (its effectors, the 3n x 3n gain)
    step, baked_aims = [1.0] * T, {}

    def shown_for(aims: dict) -> Result:
        return generator.preview([], [(t, e, a) for (t, e), a in aims.items()], settle=True) if aims else result

    def aimed_bake(shown: Result, keys_only: bool) -> None:
        bake(context, obj, problem, shown, remembered, summarise=False, keys_only=keys_only, report=report)

    tolerance = ADDON.rig_tolerance_mm
    for _ in range(ADDON.rig_rounds):
        off = [(t, e) for t, e in _rig_misses(problem, result, [b[1] for b in best], moved)
               if step[t] >= ADDON.aim_least_step]
        if not off:
            break
        aims = {(t, e): a for t, b in enumerate(best) for e, a in b[3].items()}
        tried = {}
        for t in dict.fromkeys(t for t, _ in off):
            # the keyframe's effectors the rig may move, aimed together: one bone the rig turns (a chest)
            # carries several effectors, so each one's landing depends on the others' aims
            skip = _not_the_rigs(problem, result, moved, t)
            names = tuple(e for e in problem.keyframes[t].targets if e not in skip)
            for e in skip:  # an effector whose target now moves with the pose is aimed at its target again
                aims.pop((t, e), None)
            targets = np.concatenate([problem.keyframes[t].targets[e].position for e in names])
            at = np.concatenate([aims.get((t, e), problem.keyframes[t].targets[e].position) for e in names])
            was = np.concatenate([best[t][2][e] for e in names])
            gain[t] = _gain_over(gain.get(t), names)
            aimed = at - step[t] * np.linalg.lstsq(gain[t][1], was - targets, rcond=ADDON.aim_rcond)[0]
            for i, e in enumerate(names):
                aims[t, e] = aimed[3 * i:3 * i + 3]
            tried[t] = (names, at, was)
        shown = shown_for(aims)
        # an aim the body cannot reach would cost the keyframe's other targets (its closest reach gives
        # one up, beyond those out of reach anyway): such a keyframe keeps its best aims, its step halved
        beyond = {t for t, _ in off if set(shown.report["keyframes"][t]["out_of_reach_mm"])
                  - set(result.report["keyframes"][t]["out_of_reach_mm"])}
        if beyond:
            for t in beyond:
                step[t] /= 2
            aims = {k: a for k, a in aims.items() if k[0] not in beyond} | {
                (t, e): a for t in beyond for e, a in best[t][3].items()}
            tried = {t: v for t, v in tried.items() if t not in beyond}
            shown = shown_for(aims)
        if not tried:
            continue
        aimed_bake(shown, keys_only=True)
        baked_aims = aims
        rows, moved, reached = measure()
        for t, (names, _, _) in tried.items():
            for e in names:
                past, travel, bakes = response.get((t, e), (0.0, 0.0, 0))
                response[t, e] = (max(past, float(np.linalg.norm(aims[t, e] - problem.keyframes[t].targets[e].position))),
                                  max(travel, float(np.linalg.norm(reached[t][e] - first[t][e]))), bakes + 1)
        for t, (names, at, was) in tried.items():  # Broyden's update of the keyframe's gain from this move
            da = np.concatenate([aims[t, e] for e in names]) - at
            dr = np.concatenate([reached[t][e] for e in names]) - was
            if da @ da > 0:
                j = gain[t][1]
                gain[t] = (names, j + np.outer(dr - j @ da, da) / (da @ da))
        for t in tried:
            err = judged(t, rows[t])
            # kept only if closer, and no target the rig had left alone is now missed (``_rig_misses``' rule)
            core, skip = result.report["keyframes"][t]["effector_error_mm"], _not_the_rigs(problem, result, moved, t)
            spoilt = any(best[t][1][e] <= core[e] + tolerance < mm for e, mm in rows[t].items() if e not in skip)
            if err < best[t][0] and not spoilt:
                best[t] = (err, rows[t], reached[t], {e: a for (s, e), a in aims.items() if s == t})
                step[t] = min(1.0, 2 * step[t])  # it worked: back towards full steps
            else:
                step[t] /= 2
    kept = {(t, e): a for t, b in enumerate(best) for e, a in b[3].items()}
    every_frame = bool(obj.datapose.bake_every_frame)
    if baked_aims and (every_frame or baked_aims.keys() != kept.keys()
                       or any(not np.array_equal(baked_aims[k], a) for k, a in kept.items())):
        aimed_bake(shown_for(kept), keys_only=False)  # each keyframe's best, every frame if asked
        rows, moved, _ = measure()
    return rows, moved, kept, response


def _gain_over(old: tuple | None, names: tuple) -> tuple[tuple, np.ndarray]:
    """A keyframe's gain over the effectors ``names`` (3 rows and columns each): ``old`` ((names, gain))
    where it covers them, the identity for an effector it does not."""
    if old is not None and old[0] == names:
        return old
    j = np.eye(3 * len(names))
    if old is not None:
        at = {e: i for i, e in enumerate(old[0])}
        rows = [r for e in names if e in at for r in range(3 * at[e], 3 * at[e] + 3)]
        mine = [r for i, e in enumerate(names) if e in at for r in range(3 * i, 3 * i + 3)]
        j[np.ix_(mine, mine)] = old[1][np.ix_(rows, rows)]
    return names, j


def _reach_note(result: Result) -> str:
    """What the status adds when targets were baked at their closest reach ('' when all are met)."""
    count = sum(len(entry["out_of_reach_mm"]) for entry in result.report["keyframes"])
    return f"; {count} target{'s' if count > 1 else ''} out of reach (closest reach baked)" if count else ""


def _report_warnings(obj, result: Result, report) -> None:
    """The core's warnings, one each: a target out of reach (its keyframe, effector and miss, mm), a
    direction missed, a keyframe left off balance."""
    for w in result.warnings:
        report("WARNING", f"{obj.name}: {w}")


@_limited
def regenerate(context, obj, *, report=no_report, progress=None, tolerance: float = ADDON.moved_tolerance,
               rebake: bool = True) -> Result | None:
    """Re-learn after targets moved, re-using the cached solver; a full generate when the setup changed.

    Returns the new result (None when nothing moved and nothing was baked). With nothing moved, the
    cached result is baked again when its action is not the one playing (unlinked, deleted, another
    made active, Restore, or pushed down to the NLA: a new take, as Generate bakes) and ``rebake`` (the operator's; live mode, which a frame change can call,
    leaves the action the user chose). The time taken is
    stored in ``datapose.last_time_ms`` and reported. A target moved by
    more than ``tolerance`` (Blender units) counts as moved (reading an
    unmoved empty again varies by about 1e-8); the solver then takes every
    target as read, exactly. The cache entry is
    taken out while the solver and the bake change, so an error anywhere
    leaves none (a half-updated solver never serves a later regenerate).
    """
    start = time.perf_counter()
    _warn_off_keyframe(context, obj, report)  # before reading: a frame change there discards such a move
    problem = _read_keyed(context, obj)
    entry = _valid_entry(obj, problem)
    if entry is None:
        why = "setup changed" if obj.name in CACHE else "nothing cached for it (a file opened, an undo or a rename since)"
        result = _generate(context, obj, problem, start, report, progress or _no_progress)
        report("INFO", f"{obj.name}: {why}, generated from scratch")
        return result
    moved = _moved_targets(entry, problem, tolerance)
    adt, baked = obj.animation_data, obj.datapose.result_action
    playing = baked is not None and adt is not None and adt.action == baked
    if not moved and (entry.every_frame != obj.datapose.bake_every_frame or (rebake and not playing)):
        # the same result, baked the new way, or again where its action was unlinked, deleted or replaced
        why = ("every frame" if obj.datapose.bake_every_frame else "at the keyframes") if playing else \
            "(the baked action was not playing)"
        _bake_and_cache(context, obj, entry.problem, entry.generator, entry.result, start, report,
                        lambda ms: f"baked again {why} in {ms:.0f} ms", entry.controls)
        return entry.result
    if not moved:
        report("INFO", f"{obj.name}: no target moved")
        return None
    CACHE.pop(obj.name)
    generator = entry.generator
    # one re-learn for all of them, on exactly the targets read now: a target not moved may read a
    # little differently (~1e-8: its F-curve re-evaluated after another key changed its handles), and
    # a solver that kept the older value would not be the generate from scratch it must equal
    result = generator.move_targets(_moved_targets(entry, problem, 0.0))
    problem.keyframes = generator.keyframes
    _bake_and_cache(context, obj, problem, generator, result, start, report,
                    lambda ms: f"regenerated {len(moved)} moved target(s) in {ms:.1f} ms", entry.controls)
    print(f"DataPose: {obj.name}: {obj.datapose.status}")
    return result


@_limited
def preview(context, obj, *, report=no_report, tolerance: float = ADDON.moved_tolerance) -> Result | None:
    """Live mode while a target is dragged: the cached solver's last result with each moved keyframe
    polished onto its moved targets (``Generator.preview``: nothing re-learnt), baked. The solver keeps
    its targets, so the regenerate that follows the drag re-learns and equals a fresh generate; the
    panel's measured summary is left as it was. None without a cached solver (a full generate must
    come first) or when the targets are the ones shown already."""
    start = time.perf_counter()
    problem = _read_keyed(context, obj)
    entry = _valid_entry(obj, problem)
    if entry is None or not _moved_targets(entry, problem, tolerance):
        return None
    moves = _moved_targets(entry, problem, 0.0)
    shown = tuple((t, e, np.asarray(at).tobytes(), None if d is None else np.asarray(d).tobytes())
                  for t, e, at, d in moves)
    if shown == entry.previewed:
        return None
    # a dragged target's aim moves with it (aimed as far past the new target as past the old one)
    drag = {(t, e): np.asarray(at) - entry.problem.keyframes[t].targets[e].position for t, e, at, _ in moves}
    result = entry.generator.preview(moves, [(t, e, a + drag.get((t, e), 0.0)) for (t, e), a in entry.aims.items()])
    bake(context, obj, problem, result, entry.controls, summarise=False, during_drag=True, report=report)
    entry.previewed = shown
    ms = (time.perf_counter() - start) * 1000
    obj.datapose.status, obj.datapose.stale = f"preview in {ms:.0f} ms (re-learning when the drag pauses)", True
    obj.datapose.show_run()
    return result


def _read_keyed(context, obj) -> Problem:
    """``read_problem`` after a target dragged at the current keyframe is keyed and the scene evaluated
    again: the targets are then what the keys give, as every later read (the dragged ``location``
    itself differs from its key's evaluation by ~1e-8, enough to fork a search)."""
    require_bakeable(require_armature(obj))  # before any work: what is read is to be baked
    props, scene = obj.datapose, context.scene
    if reason := time_refusal(scene):  # live mode comes here without the operators' poll
        raise DataPoseError(reason)
    empties = props.scene_empties(scene)
    if convert.key_moved_empties(empties, [k.frame for k in props.keyframes], scene=scene):
        scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)
    return read_problem(context, obj)


def _warn_off_keyframe(context, obj, report) -> None:
    """Warn of targets moved at a frame that is no keyframe: not used, and the next frame change
    discards them (``convert.moved_unkeyed``); of objects the targets follow moved and not keyed (a
    prop: ``convert.carriers_moved_unkeyed``; the user's, so never keyed here); and of targets keyed
    at frames that are no keyframes: those keys are not used either (the keyframes are the armature's,
    Setup Targets')."""
    props, scene = obj.datapose, context.scene
    frames, empties = [k.frame for k in props.keyframes], props.scene_empties(scene)
    listed = ", ".join(map(str, frames))
    at_keyframe = not scene.frame_subframe and scene.frame_current in frames
    if not at_keyframe:
        moved = convert.moved_unkeyed(empties, scene=scene)
        if moved:
            report("WARNING", f"{', '.join(o.name for o in moved)} moved at frame "
                              f"{scene.frame_current + scene.frame_subframe:g}, which is not a keyframe ({listed}): "
                              "not used, and discarded at the next frame change; move targets at a keyframe")
    for carrier, empty in convert.carriers_moved_unkeyed(empties, skip=(obj,), scene=scene):
        where = f"{carrier.name} moved at frame {scene.frame_current + scene.frame_subframe:g} without a key"
        report("WARNING", f"{where}, and the target {empty.name} follows it: the pose reaches where it is now, but "
                          f"the next frame change puts {carrier.name} back on its keys; key it to keep the move"
               if at_keyframe else f"{where}, which is not a keyframe ({listed}): the target {empty.name} follows "
                                   "it but is not used there, and the next frame change puts it back")
    # keys at other frames, or at a subframe of a keyframe (37.4 was taken for 37's, silently)
    off = {ob.name: extra for ob in empties
           if (extra := [t for t in convert.action_key_times(ob, convert.OBJECT_TRANSFORMS)
                         if t != round(t) or round(t) not in frames])}
    if off:
        shown = "; ".join(f"{name} at {', '.join(f'{t:g}' for t in extra[:5])}{' ...' if len(extra) > 5 else ''}"
                          for name, extra in off.items())
        report("WARNING", f"targets keyed at frames that are no keyframe ({listed}), not used: {shown}; "
                          "to make a frame a keyframe, key the armature there and run Setup Targets")


def _valid_entry(obj, problem: Problem) -> CacheEntry | None:
    """The cached solver of ``obj`` if it was made for this object (this session) and this setup."""
    entry = CACHE.get(obj.name)
    if entry is None or entry.session_uid != obj.session_uid or entry.fingerprint != problem.fingerprint:
        return None
    return entry


def current_keyframe(obj, scene) -> int:
    """Index of the keyframe at (or nearest to) the scene's current frame."""
    frames = [k.frame for k in obj.datapose.keyframes]
    if not frames:
        raise DataPoseError("no keyframes: run Setup Targets")
    return int(np.argmin([abs(f - scene.frame_current) for f in frames]))


@_limited
def choose_candidate(context, obj, *, step: int = 1, report=no_report) -> int:
    """Show the next (``step`` 1) or previous (-1) alternative posture at the current keyframe and re-bake.

    The alternatives are the core's k best sequences through different
    postures at that keyframe (index 0 = the best). Returns the new index.
    """

    require_armature(obj)
    problem = read_problem(context, obj)
    t, keys = current_keyframe(obj, context.scene), obj.datapose.keyframes
    browsed = [(k.frame, k.candidate, k.candidate_count) for i, k in enumerate(keys) if k.candidate and i != t]
    entry = _valid_entry(obj, problem)
    if entry is None or _moved_targets(entry, problem):
        generate(context, obj, report=no_report)  # its bake is replaced at once: the alternative's says it all
        entry = CACHE[obj.name]
    generator = entry.generator
    count = len(generator.search.alternatives(t, obj.datapose.k_best))
    index = (keys[t].candidate + step) % count
    result = generator.alternative(t, index, obj.datapose.k_best)  # refined and interpolated
    bake(context, obj, entry.problem, result, entry.controls, report=report)
    _measure(context, obj, entry.problem, result, report, entry.generator, entry.controls)
    _gave_way(obj, browsed, report)
    for i, k in enumerate(keys):
        k.candidate, k.candidate_count = (index, count) if i == t else (0, 0)
    obj.datapose.status = f"keyframe {keys[t].frame}: alternative {index + 1} of {count}" + _reach_note(result)
    report("INFO", obj.datapose.status)
    _report_warnings(obj, result, report)
    obj.datapose.show_run()
    return index


def _moved_targets(entry: CacheEntry, problem: Problem, tolerance: float = ADDON.moved_tolerance) -> list[tuple]:
    """The targets that differ from the cached solver's, in position (by more than ``tolerance``,
    Blender units) or direction: ``[(t, effector, position, direction), ...]``."""
    moved = []
    for t, (old, new) in enumerate(zip(entry.generator.keyframes, problem.keyframes, strict=True)):
        for e, target in new.targets.items():
            was = old.targets.get(e)
            if (was is None or np.linalg.norm(was.position - target.position) > tolerance
                    or not _same_direction(was.direction, target.direction, tolerance)):
                moved.append((t, e, target.position, target.direction))
    return moved


def _same_direction(a, b, tolerance: float) -> bool:
    """Whether two target directions (unit vectors or None) agree within ``tolerance``."""
    if a is None or b is None:
        return a is None and b is None
    return bool(np.linalg.norm(a - b) <= tolerance)


@_limited
def suggest_reference_frames(context, obj, *, report=no_report) -> list[int]:
    """Fill the reference frame of each keyframe that has none fixed from the target layout and timing
    (core.reference.suggest_reference_frames) and fix it; the frames fixed already, by hand or by an
    earlier Suggest, are kept (untick one to have it suggested again)."""
    props = obj.datapose
    require_armature(obj)
    if props.reference is None:
        raise DataPoseError(NO_REFERENCE)
    if all(k.use_reference_frame for k in props.keyframes):
        report("INFO", f"{obj.name}: every keyframe's reference frame is fixed, none suggested (untick one to "
                       "have it suggested again)")
        return [k.reference_frame for k in props.keyframes]
    problem = read_problem(context, obj, use_reference=True)
    model, start = problem.model, problem.options.reference_start
    pos = model.forward(problem.reference_q, full=False)[1]
    frames = core_suggest(model, problem.reference_q, problem.keyframes, pos, problem.options.reference, start=start,
                          body=SimplifiedBody(model, swivels=problem.options.settings.swivels,
                                              config=problem.options.settings.hierarchy))
    for k, f in zip(props.keyframes, frames, strict=True):
        k.reference_frame = f + start
        k.use_reference_frame = True
    report("INFO", f"{obj.name}: reference frames " + ", ".join(str(k.reference_frame) for k in props.keyframes))
    # they are fixed now, so Generate no longer tells them from the user's: said here
    for line in core_shared_frames(problem.keyframes, frames, {t for t, k in enumerate(problem.keyframes)
                                                               if k.reference_frame is None},
                                   len(problem.reference_q), start):
        report("WARNING", f"{obj.name}: {line}")
    suggested = [replace(k, reference_frame=f) for k, f in zip(problem.keyframes, frames, strict=True)]
    for misfit in core_misfits(model, suggested, pos, config=problem.options.reference,
                               outlier=problem.options.settings.hierarchy.place_outlier):
        report("WARNING", f"{obj.name}: {misfit.message(start)}")
    return [k.reference_frame for k in props.keyframes]
