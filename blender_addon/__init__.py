"""Blender side of DataPose: operators, panels and armature conversion.

Imports of the Blender-independent core go through the extension root package
with relative imports (``from ..core.skeleton import Skeleton``): installed,
that is ``bl_ext.<repo>.datapose.core``; in tests, ``tests/conftest.py``
imports the checkout as a package named ``datapose`` so the same relative
imports resolve to ``datapose.core``. Never ``import core`` from here.

This package's ``__init__`` imports bpy only inside ``register()`` /
``unregister()``, so bpy-free helpers such as ``blender_addon.armature`` and
``blender_addon.convert`` can be imported (by tests, before bpy is set up)
without starting Blender. Modules that define bpy classes (``props``,
``operators``, ``panel``) are imported inside ``register()`` and their
classes registered in order (``classes``, filled on the first register).

Modules (each docstring states its contract): ``armature`` (armature ->
core skeleton), ``convert`` (armature motion, target empties and baked
actions <-> core data); what the operators do, as plain functions:
``problem`` (read the setup into a core problem), ``setup`` (Auto Map,
reference import, target empties), ``solver`` (generate, regenerate,
alternatives; the solver cache), ``bake`` (the result into an action),
``live`` (live mode; the app handlers for file load and undo); the UI:
``props`` (``Object.datapose``), ``operators`` (``bpy.ops.datapose.*``),
``panel`` (View3D > Sidebar > DataPose).
"""

# Property groups, operators and panels, in registration order (filled by register()).
classes = ()


def _classes():
    from . import operators, panel, props

    return (*props.classes, *operators.classes, *panel.classes)


def register():
    import bpy

    from . import live, props

    global classes
    classes = _classes()
    for cls in classes:
        bpy.utils.register_class(cls)
    props.register_properties()
    live.register_handlers()


def unregister():
    import bpy

    from . import live, problem, props, solver

    live.unregister_handlers()
    props.unregister_properties()
    for cls in reversed(classes):  # the ones register() registered
        bpy.utils.unregister_class(cls)
    solver.CACHE.clear()
    problem.clear_caches()
