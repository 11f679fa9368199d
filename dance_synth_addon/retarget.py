"""Retarget a dance take onto the animator's rig: bone maps in a UI list (auto-detected, editable,
saved/loaded as JSON), a new action on the target with its own rotation modes, root motion on the
hips bone or the armature object, optional foot clean-up. The math is core/retarget.py."""
import json
import os

import bpy
import numpy as np
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper
from mathutils import Quaternion

from . import bake
from .ops import Guarded
from .ui import _DancePanel
from .core import bonemap
from .core import retarget as rt
from .core.errors import InputError

RESULT_KEY = "dance_synth_retarget"


def rig_description(rig_obj, follows=None):
    """The target's rest pose as a core TargetRig (bones parents-first, core frame). A preset's
    'parents' (bonemap.rig_extras; pass them as `follows` if already known) replace the hierarchy
    parent of constraint-driven controls."""
    bones = list(rig_obj.data.bones)
    if follows is None:
        _, follows = bonemap.rig_extras([b.name for b in bones])
    by_name = {b.name: b for b in bones}

    def parent(b):
        return by_name[follows[b.name]] if b.name in follows else b.parent

    order, seen = [], set()

    def visit(b):
        if b.name in seen:
            return
        seen.add(b.name)
        if parent(b) is not None:
            visit(parent(b))
        order.append(b)

    for b in bones:
        visit(b)
    names = [b.name for b in order]
    idx = {n: i for i, n in enumerate(names)}
    parents = np.array([idx[parent(b).name] if parent(b) else -1 for b in order])
    heads = bake.to_core(np.array([b.head_local for b in order]))
    tails = bake.to_core(np.array([b.tail_local for b in order]))
    C = bake.CORE_TO_BLENDER
    rest = np.einsum("ji,njk->nik", C, np.array([np.array(b.matrix_local)[:3, :3] for b in order]))
    return rt.TargetRig(names, parents, heads, tails, rest)


def mapping_from_settings(s, rig_obj):
    """The UI list's map if it has entries, else the auto-detected one."""
    if len(s.bone_map):
        return {it.source: it.target for it in s.bone_map if it.target}
    return bonemap.detect([b.name for b in rig_obj.data.bones])[1]


def fill_settings(s, mapping, preset_name):
    s.bone_map.clear()
    for j in rt_joint_names():
        it = s.bone_map.add()
        it.source, it.target = j, mapping.get(j, "")
    s.bone_map_preset = preset_name


def rt_joint_names():
    from .core.skeleton import JOINT_NAMES
    return JOINT_NAMES


def _euler_keys(quats, mode):
    out = np.zeros((len(quats), 3))
    prev = None
    for t, q in enumerate(quats):
        e = Quaternion(q).to_euler(mode, prev) if prev is not None else Quaternion(q).to_euler(mode)
        out[t] = e
        prev = e
    return out


def retarget(context, dance_arm, rig_obj, mapping=None, root_motion="BONE", clean_feet=True, action=None):
    """Write the dance armature's take (its active action, or `action`) onto rig_obj as a new action."""
    if rig_obj is None or rig_obj.type != "ARMATURE":
        raise InputError("pick a target armature")
    if rig_obj == dance_arm:
        raise InputError("the target rig is the dance armature itself")
    if bake.skeleton_of(dance_arm) is None:
        raise InputError(f"{dance_arm.name if dance_arm else 'nothing'} is not a dance_synth armature")
    action = action or (dance_arm.animation_data.action if dance_arm.animation_data else None)
    if action is None or bake.ACTION_KEY not in action.keys():
        raise InputError("the dance armature has no take to retarget")
    names = [b.name for b in rig_obj.data.bones]
    if mapping is None:
        _, mapping = bonemap.detect(names)
    bonemap.check(mapping, names)
    skel, rot, root, contacts, fps, start = bake.read_motion(dance_arm, action)
    switches, follows = bonemap.rig_extras(names)     # once, for the transfer and the keyed switches
    rig = rig_description(rig_obj, follows).subset(mapping.values())
    res = rt.retarget(skel, rot, root, rig, mapping, contacts=contacts, clean_feet=clean_feet)
    frames = (start + np.arange(rot.shape[0])).astype(np.float32)
    info = json.loads(action[bake.ACTION_KEY])
    new, slot, cbag = bake.new_action(rig_obj, f"{action.name}_{rig_obj.name}")
    for jn, bn in mapping.items():
        i = rig.index(bn)
        pb = rig_obj.pose.bones[bn]
        q = res.basis[:, i]
        if pb.rotation_mode == "QUATERNION":
            for k in range(4):
                bake.write_fcurve(cbag, f'pose.bones["{bn}"].rotation_quaternion', k, frames, q[:, k], bn)
        elif pb.rotation_mode == "AXIS_ANGLE":
            from .core import quat
            v = quat.log(q)
            ang = np.linalg.norm(v, axis=-1)
            ax = np.where(ang[:, None] > 1e-9, v / np.maximum(ang[:, None], 1e-9), [0.0, 1.0, 0.0])
            vals = np.column_stack([ang, ax])
            for k in range(4):
                bake.write_fcurve(cbag, f'pose.bones["{bn}"].rotation_axis_angle', k, frames, vals[:, k], bn)
        else:
            e = _euler_keys(q, pb.rotation_mode)
            for k in range(3):
                bake.write_fcurve(cbag, f'pose.bones["{bn}"].rotation_euler', k, frames, e[:, k], bn)
    # rig switches the transfer relies on (Rigify: FK on, limbs follow the torso), keyed in the
    # new action so the rig's own settings stay untouched
    for bn, kv in switches.items():
        for prop, value in kv.items():
            if prop in rig_obj.pose.bones[bn].keys():
                bake.write_fcurve(cbag, f'pose.bones["{bn}"]["{prop}"]', 0, frames[[0, -1]],
                                  np.full(2, value, np.float32), bn)
    # root translation: pose location is in the hips bone's rest frame (its parents stay at rest)
    hb = rig_obj.data.bones[mapping["Hips"]]
    head = np.array(hb.head_local)
    R = np.array(hb.matrix_local)[:3, :3]
    p = bake.to_blender(res.hips_pos)
    delta = p - head
    if root_motion == "OBJECT":
        horiz = delta * np.array([1.0, 1.0, 0.0])
        mw = np.array(rig_obj.matrix_world)
        obj_loc = np.array(rig_obj.location) + horiz @ mw[:3, :3].T
        for k in range(3):
            bake.write_fcurve(cbag, "location", k, frames, obj_loc[:, k], "Object Transforms")
        delta = delta - horiz
    loc = delta @ R
    for k in range(3):
        bake.write_fcurve(cbag, f'pose.bones["{hb.name}"].location', k, frames, loc[:, k], hb.name)
    new[RESULT_KEY] = json.dumps({"source_action": action.name, "rig": rig_obj.name, "map": mapping,
                                  "root_motion": root_motion, "clean_feet": bool(clean_feet),
                                  "scale": res.scale, "fps": fps, "start_frame": int(start),
                                  "style": info.get("style"), "seed": info.get("seed")})
    new["dance_contacts"] = contacts.ravel().tolist()
    bake.assign_action(rig_obj, new)
    if rig_obj.animation_data.action_slot is None or rig_obj.animation_data.action != new:
        rig_obj.animation_data.action = new
        rig_obj.animation_data.action_slot = slot
    return new


class DANCE_SYNTH_UL_bone_map(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.source)
        rig = context.scene.dance_synth.target_rig
        if rig is not None and rig.type == "ARMATURE":
            row.prop_search(item, "target", rig.data, "bones", text="")
        else:
            row.prop(item, "target", text="")


class DANCE_SYNTH_OT_bone_map_detect(bpy.types.Operator):
    """Fill the bone map from the target rig's bone names (preset, else fuzzy matching)"""
    bl_idname = "dance_synth.bone_map_detect"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = context.scene.dance_synth
        if s.target_rig is None or s.target_rig.type != "ARMATURE":
            self.report({"ERROR"}, "pick a target armature first")
            return {"CANCELLED"}
        name, mapping = bonemap.detect([b.name for b in s.target_rig.data.bones])
        fill_settings(s, mapping, name)
        missing = [j for j in bonemap.REQUIRED if j not in mapping]
        self.report({"WARNING"} if missing else {"INFO"},
                    f"Bone map: {name}" + (f"; map these by hand: {', '.join(missing)}" if missing else ""))
        return {"FINISHED"}


class DANCE_SYNTH_OT_bone_map_save(Guarded, bpy.types.Operator, ExportHelper):
    """Save the bone map as a JSON file"""
    bl_idname = "dance_synth.bone_map_save"
    bl_label = "Save Bone Map"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def run(self, context):
        s = context.scene.dance_synth
        bonemap.save_map_file(self.filepath, os.path.splitext(os.path.basename(self.filepath))[0],
                              {it.source: it.target for it in s.bone_map})


class DANCE_SYNTH_OT_bone_map_load(Guarded, bpy.types.Operator, ImportHelper):
    """Load a bone map JSON file (a preset or one you saved)"""
    bl_idname = "dance_synth.bone_map_load"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def run(self, context):
        d = bonemap.load_map_file(self.filepath)
        fill_settings(context.scene.dance_synth, d["map"], d["name"])


class DANCE_SYNTH_OT_retarget(Guarded, bpy.types.Operator):
    """Retarget the active dance take onto the target rig as a new action"""
    bl_idname = "dance_synth.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        s = context.scene.dance_synth
        if s.target_rig is None:
            raise InputError("pick a target armature")
        act = retarget(context, s.armature, s.target_rig, mapping_from_settings(s, s.target_rig),
                       s.root_motion, s.foot_cleanup)
        return f"Retargeted onto {s.target_rig.name}: {act.name}"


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
        col.template_list("DANCE_SYNTH_UL_bone_map", "", s, "bone_map", s, "bone_map_index", rows=6)
        col.prop(s, "root_motion")
        col.prop(s, "foot_cleanup")
        col.operator("dance_synth.retarget", icon="ARMATURE_DATA")


classes = (DANCE_SYNTH_UL_bone_map, DANCE_SYNTH_OT_bone_map_detect, DANCE_SYNTH_OT_bone_map_save,
           DANCE_SYNTH_OT_bone_map_load, DANCE_SYNTH_OT_retarget, DANCE_SYNTH_PT_retarget)
