"""Panels: View3D > Sidebar > Dance (source, melody line, dance, generate, retarget) and the
melody tools in Graph Editor > Sidebar > Dance."""
import bpy

from . import melody_curve


class _DancePanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Dance"


class DANCE_SYNTH_PT_source(_DancePanel, bpy.types.Panel):
    bl_label = "Source"
    bl_idname = "DANCE_SYNTH_PT_source"

    def draw(self, context):
        s = context.scene.dance_synth
        col = self.layout.column()
        col.prop(s, "source")
        if s.source == "AUDIO":
            col.operator("dance_synth.load_audio", icon="SOUND")
            if s.audio_path:
                col.label(text=bpy.path.basename(s.audio_path), icon="FILE_SOUND")
        elif s.source == "MIDI":
            col.operator("dance_synth.load_midi", icon="FILE")
            if s.midi_path:
                col.label(text=bpy.path.basename(s.midi_path))
        elif s.source == "DRAWN":
            col.label(text="Draw or edit the curve in the Graph Editor")
        else:
            col.label(text="Random dance: no melody control")


def draw_melody(layout, context):
    s = context.scene.dance_synth
    rng = melody_curve.value_range(context.scene)
    col = layout.column(align=True)
    if rng is None:
        col.label(text="No melody curve yet", icon="INFO")
    else:
        col.label(text=f"{rng[2]} keys, range {rng[0]:.2f} .. {rng[1]:.2f}")
    col.operator("dance_synth.melody_reset", icon="FILE_REFRESH")
    row = col.row(align=True)
    row.prop(s, "preset", text="")
    row.operator("dance_synth.melody_preset", text="Apply")
    if s.preset == "PULSES":
        col.prop(s, "preset_tempo")
    row = col.row(align=True)
    row.prop(s, "melody_scale")
    row.prop(s, "melody_offset")
    col.operator("dance_synth.melody_scale")


class DANCE_SYNTH_PT_melody(_DancePanel, bpy.types.Panel):
    bl_label = "Melody Line"
    bl_idname = "DANCE_SYNTH_PT_melody"

    def draw(self, context):
        draw_melody(self.layout, context)
        self.layout.label(text="Edit 'dance_melody' on the Scene in the Graph Editor")


class DANCE_SYNTH_PT_dance(_DancePanel, bpy.types.Panel):
    bl_label = "Dance"
    bl_idname = "DANCE_SYNTH_PT_dance"

    def draw(self, context):
        s = context.scene.dance_synth
        col = self.layout.column()
        col.prop(s, "style")
        col.prop(s, "seed")
        col.prop(s, "takes")
        col.prop(s, "only_take")
        col.prop(s, "temperature")
        col.prop(s, "melody_follow")
        col.prop(s, "seconds")
        col.prop(s, "foot_lock")
        col.prop(s, "keep_on_stage")
        if s.source == "NONE":
            col.prop(s, "keep_moving")
        col.prop(s, "clean_start")
        col.prop(s, "beat_sync")
        if s.beat_sync > 0 and s.source == "DRAWN" and not s.beats_json:
            col.prop(s, "preset_tempo", text="Tempo (BPM)")


class DANCE_SYNTH_PT_generate(_DancePanel, bpy.types.Panel):
    bl_label = "Generate"
    bl_idname = "DANCE_SYNTH_PT_generate"

    def draw(self, context):
        s = context.scene.dance_synth
        col = self.layout.column()
        if s.source in ("AUDIO", "MIDI") and not (s.audio_path or s.midi_path) and not melody_curve.has_keys(context.scene):
            col.label(text="Nothing loaded: Generate makes a random dance", icon="INFO")
        elif s.source == "DRAWN" and not melody_curve.has_keys(context.scene):
            col.label(text="Draw a melody line in the Graph Editor first", icon="ERROR")
        col.scale_y = 1.3
        col.operator("dance_synth.generate", icon="PLAY")
        col = self.layout.column()
        col.label(text="Bundled weights: research use only (README)", icon="INFO")
        col.prop(s, "armature")
        if s.armature:
            col.prop(s, "take")
            row = col.row(align=True)
            row.prop(s, "continue_seconds")
            row.operator("dance_synth.continue_take", text="Continue")


class DANCE_SYNTH_PT_graph_melody(bpy.types.Panel):
    bl_space_type = "GRAPH_EDITOR"
    bl_region_type = "UI"
    bl_category = "Dance"
    bl_label = "Melody Line"
    bl_idname = "DANCE_SYNTH_PT_graph_melody"

    def draw(self, context):
        self.layout.operator("dance_synth.melody_draw", icon="GREASEPENCIL")
        draw_melody(self.layout, context)


class DANCE_SYNTH_UL_bone_map(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.source)
        rig = context.scene.dance_synth.target_rig
        if rig is not None and rig.type == "ARMATURE":
            row.prop_search(item, "target", rig.data, "bones", text="")
        else:
            row.prop(item, "target", text="")


class DANCE_SYNTH_PT_retarget(_DancePanel, bpy.types.Panel):
    bl_label = "Retarget"
    bl_idname = "DANCE_SYNTH_PT_retarget"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.dance_synth
        col = self.layout.column()
        col.prop(s, "target_rig")
        row = col.row(align=True)
        row.operator("dance_synth.bone_map_detect", icon="BONE_DATA")
        row.operator("dance_synth.bone_map_load", text="", icon="FILEBROWSER")
        row.operator("dance_synth.bone_map_save", text="", icon="FILE_TICK")
        if s.bone_map_preset:
            col.label(text=f"Map: {s.bone_map_preset}")
        for level, msg in _report_lines(s):      # what Detect / Retarget found: warnings stay visible
            col.label(text=msg, icon="ERROR" if level == "WARNING" else "INFO")
        col.template_list("DANCE_SYNTH_UL_bone_map", "", s, "bone_map", s, "bone_map_index", rows=6)
        col.prop(s, "root_motion")
        col.prop(s, "foot_cleanup")
        col.operator("dance_synth.retarget", icon="ARMATURE_DATA")


def _report_lines(s):
    import json
    try:
        lines = json.loads(s.retarget_report or "[]")
    except ValueError:
        return []
    return [(lv, m) for lv, m in lines if isinstance(m, str)][:8]


classes = (DANCE_SYNTH_PT_source, DANCE_SYNTH_PT_melody, DANCE_SYNTH_PT_dance, DANCE_SYNTH_PT_generate,
           DANCE_SYNTH_UL_bone_map, DANCE_SYNTH_PT_retarget, DANCE_SYNTH_PT_graph_melody)
