"""DataPose core: Blender-independent kinematics, retargeting and search.

numpy and scipy only; never imports bpy. Relative imports only, so the same
code runs as ``core`` from a checkout and as ``bl_ext.<repo>.datapose.core``
inside an installed extension.
"""
