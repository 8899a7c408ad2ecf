"""The DataPose panel: View3D > Sidebar > DataPose."""

from __future__ import annotations

import bpy

from ..core.targets import EFFECTORS


def _armature(context):
    obj = context.active_object
    return obj if obj is not None and obj.type == 'ARMATURE' else None


class _Panel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "DataPose"


class _SubPanel(_Panel):
    """A section of the main panel, shown when an armature is active."""

    bl_parent_id = "DATAPOSE_PT_main"

    @classmethod
    def poll(cls, context):
        return _armature(context) is not None


class DATAPOSE_PT_main(_Panel, bpy.types.Panel):
    bl_label = "DataPose"
    bl_idname = "DATAPOSE_PT_main"

    def draw(self, context):
        layout = self.layout
        obj = _armature(context)
        if obj is None:
            layout.label(text="Select an armature", icon='INFO')
            return
        props = obj.datapose
        col = layout.column(align=True)
        row = col.row(align=True)
        row.scale_y = 1.4
        row.operator("datapose.generate", icon='PLAY')
        row.operator("datapose.regenerate", icon='FILE_REFRESH')
        row = col.row(align=True)
        row.prop(props, "live", toggle=True, icon='REC')
        row.operator("datapose.restore_action", text="Restore", icon='LOOP_BACK')
        if props.status:
            layout.label(text=props.status)


class DATAPOSE_PT_mapping(_SubPanel, bpy.types.Panel):
    bl_label = "Mapping"
    bl_options = {'DEFAULT_CLOSED'}  # noqa: RUF012

    def draw(self, context):
        layout = self.layout
        obj = _armature(context)
        props = obj.datapose
        layout.operator("datapose.auto_map", icon='BONE_DATA')
        missing = [it for it in props.mapping if not it.bone and not it.optional]
        if missing:
            box = layout.box()
            box.alert = True
            box.label(text="Unmapped: " + ", ".join(it.role for it in missing), icon='ERROR')
        col = layout.column(align=True)
        for it in props.mapping:
            row = col.row(align=True)
            row.alert = not it.bone and not it.optional
            row.prop_search(it, "bone", obj.data, "bones", text=it.role)
            if row.alert and it.candidates:
                col.label(text=f"  try: {it.candidates}")


class DATAPOSE_PT_targets(_SubPanel, bpy.types.Panel):
    bl_label = "Targets and Keyframes"

    def draw(self, context):
        layout = self.layout
        props = _armature(context).datapose
        layout.operator("datapose.setup_targets", icon='EMPTY_AXIS')
        col = layout.column(align=True)
        for e in EFFECTORS:
            row = col.row(align=True)
            row.alert = getattr(props, e) is None
            row.prop(props, e)
        layout.label(text="Reference")
        row = layout.row(align=True)
        row.prop(props, "reference", text="")
        row.operator("datapose.import_reference", text="", icon='IMPORT')
        layout.operator("datapose.suggest_reference_frames", icon='VIEWZOOM')
        if props.keyframes:
            grid = layout.grid_flow(columns=4, align=True, row_major=True)
            for label in ("Frame", "Ref", "Error mm", "Balance"):
                grid.label(text=label)
            current = context.scene.frame_current
            for k in props.keyframes:
                frame = grid.row()
                frame.alert = bool(k.out_of_reach)
                frame.label(text=str(k.frame), icon='KEYFRAME_HLT' if k.frame == current else 'KEYFRAME')
                sub = grid.row(align=True)
                sub.prop(k, "use_reference_frame", text="")
                sub.prop(k, "reference_frame", text="")
                err = grid.row()
                err.alert = k.error_mm > 1.0 or bool(k.out_of_reach)
                err.label(text=f"{k.error_mm:.2f}")
                grid.label(text="inside" if k.balance_inside else "outside",
                           icon='CHECKMARK' if k.balance_inside else 'ERROR')
            far = [k for k in props.keyframes if k.out_of_reach]
            if far:
                col = layout.column(align=True)
                col.alert = True
                for k in far:
                    col.label(text=f"Frame {k.frame}: out of reach: {k.out_of_reach}", icon='ERROR')
                col.label(text="The closest reach is baked; move these targets closer")


class DATAPOSE_PT_candidates(_SubPanel, bpy.types.Panel):
    bl_label = "Candidates"

    def draw(self, context):
        layout = self.layout
        props = _armature(context).datapose
        row = layout.row(align=True)
        row.operator("datapose.previous_candidate", text="", icon='TRIA_LEFT')
        shown = next((k for k in props.keyframes if k.frame == context.scene.frame_current), None)
        if shown is None:
            text = "Go to a keyframe"
        elif shown.candidate_count:
            text = f"Alternative {shown.candidate + 1} of {shown.candidate_count}"
        else:
            text = f"Alternative {shown.candidate + 1}"
        row.label(text=text)
        row.operator("datapose.next_candidate", text="", icon='TRIA_RIGHT')
        if props.keyframes:
            layout.label(text=f"Max effector error {props.max_error_mm:.2f} mm, last run {props.last_time_ms:.0f} ms")


class DATAPOSE_PT_settings(_SubPanel, bpy.types.Panel):
    bl_label = "Settings"
    bl_options = {'DEFAULT_CLOSED'}  # noqa: RUF012

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        props = _armature(context).datapose
        layout.prop(props, "use_mu")
        layout.prop(props, "sigma_mode")
        layout.prop(props, "sigma")
        layout.prop(props, "candidates")
        layout.prop(props, "swivels")
        layout.prop(props, "k_best")
        layout.prop(props, "solver")
        layout.prop(props, "bake_every_frame")


classes = (DATAPOSE_PT_main, DATAPOSE_PT_mapping, DATAPOSE_PT_targets, DATAPOSE_PT_candidates,
           DATAPOSE_PT_settings)
