"""Blender side of DataPose: operators, panels and armature conversion.

Imports of the Blender-independent core go through the extension root package
with relative imports (``from ..core.skeleton import Skeleton``): installed,
that is ``bl_ext.<repo>.datapose.core``; in tests, ``tests/conftest.py``
imports the checkout as a package named ``datapose`` so the same relative
imports resolve to ``datapose.core``. Never ``import core`` from here.

This package's ``__init__`` imports bpy only inside ``register()`` /
``unregister()``, so bpy-free helpers such as ``blender_addon.armature`` can be
imported (by tests, before bpy is set up) without starting Blender. Modules
that define bpy classes (operators, panels) are imported inside
``register()`` and their classes registered in order.
"""

# Operators, panels and property groups, in registration order
# (added by later issues).
classes = ()


def register():
    import bpy

    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    import bpy

    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
