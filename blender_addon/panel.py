"""The DataPose panel: View3D > Sidebar > DataPose, and its keyframe list."""

from __future__ import annotations

import textwrap

import bpy

from ..core.targets import EFFECTORS
from .armature import transform_refusal


def _armature(context):
    obj = context.active_object
    return obj if obj is not None and obj.type == 'ARMATURE' else None


def _title(role: str) -> str:
    return role.replace("_", " ").title()


class DATAPOSE_UL_keyframes(bpy.types.UIList):
    """The keyframes: frame, fixed reference frame, largest hand/foot miss, balance."""

    def draw_item(self, context, layout, data, item, _icon, _active_data, _active_propname, _index):
        current = item.frame == context.scene.frame_current
        if self.layout_type == 'GRID':
            layout.label(text=str(item.frame))
            return
        split = layout.split(factor=0.25)
        split.label(text=str(item.frame), icon='KEYFRAME_HLT' if current else 'KEYFRAME')
        row = split.row(align=True)
        row.prop(item, "use_reference_frame", text="")
        sub = row.row(align=True)
        sub.active = item.use_reference_frame
        sub.prop(item, "reference_frame", text="")
        row = split.row(align=True)
        row.active = not data.stale
        err = row.row()
        err.alert = not data.stale and (item.error_mm > 1.0 or bool(item.out_of_reach))
        err.label(text=f"{item.error_mm:.2f} mm")
        row.label(text="", icon='CHECKMARK' if item.balance_inside else 'ERROR')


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
            row = layout.row()
            row.alert = props.stale
            row.label(text=props.status, icon='ERROR' if props.stale else 'INFO')
        if props.warnings:
            col = layout.column(align=True)
            width = max(20, int(context.region.width / (7 * context.preferences.system.ui_scale)))
            for line in props.warnings.splitlines():  # wrapped to the sidebar's width: they run long
                for i, part in enumerate(textwrap.wrap(line, width)):
                    col.label(text=part, icon='ERROR' if i == 0 else 'BLANK1')
        if transform_refusal(obj):  # the reason is Generate's tooltip
            row = layout.row()
            row.alert = True
            row.label(text="Object scale not supported: make it uniform", icon='ERROR')


class DATAPOSE_PT_mapping(_SubPanel, bpy.types.Panel):
    bl_label = "Mapping"
    bl_options = {'DEFAULT_CLOSED'}  # noqa: RUF012

    def draw(self, context):
        layout = self.layout
        obj = _armature(context)
        props = obj.datapose
        layout.operator("datapose.auto_map", icon='BONE_DATA')
        missing = props.unmapped_roles()
        if missing:
            box = layout.box()
            box.alert = True
            box.label(text="Unmapped: " + ", ".join(_title(r) for r in missing), icon='ERROR')
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(align=True)
        for it in props.mapping:
            row = col.row(align=True)
            row.alert = not it.bone and not it.optional
            row.prop_search(it, "bone", obj.data, "bones", text=_title(it.role))
            if row.alert and it.candidates:
                col.label(text=f"Candidates: {it.candidates}")


class DATAPOSE_PT_targets(_SubPanel, bpy.types.Panel):
    bl_label = "Targets and Keyframes"

    def draw(self, context):
        layout = self.layout
        props = _armature(context).datapose
        layout.operator("datapose.setup_targets", icon='EMPTY_AXIS')
        col = layout.column(align=True)
        col.use_property_split = True
        col.use_property_decorate = False
        for e in EFFECTORS:
            row = col.row(align=True)
            row.alert = getattr(props, e) is None
            row.prop(props, e)
        row = col.row(align=True)
        row.prop(props, "reference")
        row.operator("datapose.import_reference", text="", icon='IMPORT')
        layout.operator("datapose.suggest_reference_frames", icon='VIEWZOOM')
        if not props.keyframes:
            return
        split = layout.split(factor=0.25)
        for text in ("Frame", "Reference", "Error, Balance"):
            split.label(text=text)
        layout.template_list("DATAPOSE_UL_keyframes", "", props, "keyframes", props, "active_keyframe",
                             rows=min(len(props.keyframes), 5))
        if props.stale:
            layout.label(text="Results of an earlier run: the last one failed", icon='ERROR')
            return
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
            row = layout.row()
            row.active = not props.stale
            row.label(text=f"Max effector error {props.max_error_mm:.2f} mm, last run {props.last_time_ms:.0f} ms")


class DATAPOSE_PT_settings(_SubPanel, bpy.types.Panel):
    bl_label = "Settings"
    bl_options = {'DEFAULT_CLOSED'}  # noqa: RUF012

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        props = _armature(context).datapose
        layout.prop(props, "use_mu")
        estimated = layout.column()
        estimated.active = props.use_mu  # with μ = 0 no reference is read: σ is σ Value for every joint
        estimated.prop(props, "sigma_mode")
        layout.prop(props, "sigma")
        layout.prop(props, "candidates")
        layout.prop(props, "swivels")
        layout.prop(props, "k_best")
        layout.prop(props, "solver")
        layout.prop(props, "bake_every_frame")


classes = (DATAPOSE_UL_keyframes, DATAPOSE_PT_main, DATAPOSE_PT_mapping, DATAPOSE_PT_targets,
           DATAPOSE_PT_candidates, DATAPOSE_PT_settings)
