"""DataPose: natural full-body poses from hand/foot targets, learnt from mocap.

This folder is the Blender extension root (``bl_ext.<repo>.datapose`` when
installed). Keep this module import-light: nothing here imports bpy at import
time, so ``python -m core ...`` and pytest can import the package without
Blender. The Blender UI lives in ``blender_addon`` and is imported only by
``register()``.
"""


def register():
    from . import blender_addon

    blender_addon.register()


def unregister():
    from . import blender_addon

    blender_addon.unregister()
