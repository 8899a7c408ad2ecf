"""Live mode, and the add-on's other app handlers.

Contract: a ``depsgraph_update_post`` handler notices transform updates of
any armature's target empties (when that armature's ``datapose.live`` is
on). It schedules, with ``bpy.app.timers``, a preview at once
(``solver.preview``: the dragged keyframe polished onto the moved target
and baked, nothing re-learnt, no undo step) and a debounced
``solver.regenerate`` (``AddonConfig.live_delay`` after the last move: the full
re-learn, one undo step). Errors go to the armature's status line and to
``operators.REPORTS``, never to a traceback.

Loading a .blend (``load_post``) drops every cache of the old file: the
solvers, the body models and references (``problem.clear_caches``) and the
live runs pending. Undo and redo (``undo_post``, ``redo_post``) drop the
solvers: the actions they baked may be gone, so the next Regenerate is a
fresh Generate. All handlers are ``@persistent`` (they survive a file load)
and registered with the add-on.
"""

from __future__ import annotations

import bpy

from ..core.config import ADDON
from ..core.mapping import MappingError
from . import convert, problem, solver
from .operators import record
from .problem import DataPoseError

_pending: set[str] = set()
_previews: set[str] = set()
_busy = False


def _live_armatures(scene):
    for obj in scene.objects:
        if obj.type == 'ARMATURE' and obj.datapose.live:
            yield obj


def _run_live(names: set[str], work) -> None:
    """``work(context, obj, report)`` for each live armature of ``names`` (the set is emptied), our own
    depsgraph updates ignored meanwhile; errors go to the status line and the reports, warnings to the
    reports and the panel (``datapose.warnings``: a timer has no report of its own)."""
    global _busy
    context = bpy.context
    todo = sorted(names)
    names.clear()
    _busy = True
    try:
        for name in todo:
            obj = context.scene.objects.get(name)
            if obj is None or not obj.datapose.live:
                continue
            obj.datapose.begin_run()

            def report(level: str, message: str, props=obj.datapose) -> None:
                record(level, message)
                props.note(level, message)

            try:
                work(context, obj, report)
            except (DataPoseError, MappingError) as e:
                record('ERROR', str(e))
                obj.datapose.mark_failed(str(e))
    finally:
        _busy = False


def _preview_timer():
    """Preview every armature whose targets are being dragged (runs once, at the next event loop turn)."""
    _run_live(_previews, lambda context, obj, report: solver.preview(context, obj, report=report))


def _regenerate(context, obj, report) -> None:
    result = solver.regenerate(context, obj, report=report, rebake=False)
    if result is not None:
        _undo_push("DataPose Live")


def _live_timer():
    """Regenerate every armature whose targets moved (runs once, ``AddonConfig.live_delay`` after the last move)."""
    _run_live(_pending, _regenerate)
    # returning None: the timer does not repeat


def _undo_push(message: str) -> None:
    """An undo step for a change made outside an operator (the live timer); skipped where there is no
    undo stack to push to (e.g. no window)."""
    try:
        if bpy.ops.ed.undo_push.poll():
            bpy.ops.ed.undo_push(message=message)
    except RuntimeError as e:
        record('WARNING', f"no undo step for {message}: {e}")


def schedule_live(name: str, delay: float = ADDON.live_delay) -> None:
    """A preview of armature ``name`` at once, and (re)start its debounce timer."""
    _previews.add(name)
    if not bpy.app.timers.is_registered(_preview_timer):
        bpy.app.timers.register(_preview_timer, first_interval=0.0)
    _pending.add(name)
    if bpy.app.timers.is_registered(_live_timer):
        bpy.app.timers.unregister(_live_timer)
    bpy.app.timers.register(_live_timer, first_interval=delay)


@bpy.app.handlers.persistent
def on_depsgraph_update(scene, depsgraph):
    if _busy:
        return
    moved = {u.id.original.name for u in depsgraph.updates
             if u.is_updated_transform and isinstance(u.id, bpy.types.Object)}
    if not moved:
        return
    for obj in _live_armatures(scene):
        if any(ob.name in moved for ob in obj.datapose.empties().values()):
            schedule_live(obj.name)


def _cancel_pending() -> None:
    for timer in (_live_timer, _preview_timer):
        if bpy.app.timers.is_registered(timer):
            bpy.app.timers.unregister(timer)
    _pending.clear()
    _previews.clear()


@bpy.app.handlers.persistent
def on_load_post(*_args):
    """A .blend was loaded: nothing cached for the old file may be used on the new one."""
    solver.CACHE.clear()
    problem.clear_caches()
    convert.note_keepers()
    _cancel_pending()


@bpy.app.handlers.persistent
def on_undo_redo(*_args):
    """Undo or redo restored other data: the cached solvers may not be what is baked any more, nor the
    armatures that keep their ids the ones noted (``convert.note_keepers``)."""
    solver.CACHE.clear()
    convert.note_keepers()


#: (handler list name, handler) registered with the add-on
_HANDLERS = (("depsgraph_update_post", on_depsgraph_update), ("load_post", on_load_post),
             ("undo_post", on_undo_redo), ("redo_post", on_undo_redo))


def register_handlers():
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if fn not in handlers:
            handlers.append(fn)
    try:  # enabled in a session with a file open (at start-up, the file's load_post does it)
        convert.note_keepers()
    except AttributeError:  # bpy.data is restricted while Blender starts
        pass


def unregister_handlers():
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if fn in handlers:
            handlers.remove(fn)
    _cancel_pending()
