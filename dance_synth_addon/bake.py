"""Motion -> Blender: the dance armature (with a simple skinned mesh so renders show a figure)
and one action per take, written in bulk through the 5.0 slotted-action channelbag API.

This is the one place where core's frame (Y up, facing +Z) becomes Blender's (Z up, facing -Y):
core (x, y, z) -> Blender (x, -z, y).
"""
import json

import bpy
import numpy as np
from bpy_extras.anim_utils import action_ensure_channelbag_for_slot

from .core import quat, retime
from .core.skeleton import Skeleton

CORE_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
SKELETON_KEY = "dance_synth_skeleton"
ACTION_KEY = "dance_synth"
_LINEAR = None


def scene_fps(scene):
    """The scene's frame rate in frames per second (fps / fps_base): the one place it is computed."""
    return scene.render.fps / scene.render.fps_base


def to_blender(v):
    """(..., 3) core vectors -> Blender."""
    return np.asarray(v) @ CORE_TO_BLENDER.T


def to_core(v):
    return np.asarray(v) @ CORE_TO_BLENDER


def rest_floor_offset(skel):
    """Core y offset that puts the rest pose's lowest point (toe tips) on the floor."""
    return skel.rest_hips_height()


def _bone_tail(skel, j, rest):
    children = [c for c in range(len(skel.names)) if skel.parents[c] == j]
    name = skel.names[j]
    prefer = {"Hips": "Spine", "Chest": "Neck"}
    if name in prefer:
        return rest[skel.index[prefer[name]]]
    if children:
        return rest[children[0]]
    return rest[j] + skel.tips[name]


def create_armature(context, skel, name="DanceRig", with_mesh=True):
    """A new armature object for `skel` standing on the floor at the origin; returns the object."""
    rest = skel.rest_positions()
    rest[:, 1] += rest_floor_offset(skel)
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    context.scene.collection.objects.link(obj)
    arm[SKELETON_KEY] = json.dumps(skel.to_dict())
    prev_active = context.view_layer.objects.active
    context.view_layer.objects.active = obj
    with context.temp_override(active_object=obj, object=obj, selected_objects=[obj]):
        bpy.ops.object.mode_set(mode="EDIT")
        for j, n in enumerate(skel.names):
            eb = arm.edit_bones.new(n)
            head = to_blender(rest[j])
            tail = to_blender(_bone_tail(skel, j, rest))
            eb.head, eb.tail = head.tolist(), tail.tolist()
            d = (tail - head) / max(np.linalg.norm(tail - head), 1e-9)
            eb.align_roll((0.0, 0.0, 1.0) if abs(d[1]) > 0.7 else (0.0, -1.0, 0.0))
            if skel.parents[j] >= 0:
                eb.parent = arm.edit_bones[skel.names[skel.parents[j]]]
                eb.use_connect = False
        bpy.ops.object.mode_set(mode="OBJECT")
    context.view_layer.objects.active = prev_active if prev_active is not None else obj
    context.view_layer.update()
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    if with_mesh:
        _add_body_mesh(context, obj, skel)
    return obj


def _add_body_mesh(context, arm_obj, skel):
    """One mesh: a tapered box per bone, each skinned 100 % to its bone (armature modifier)."""
    verts, faces, groups = [], [], []
    for bone in arm_obj.data.bones:
        m = np.array(bone.matrix_local)
        L = bone.length
        r = 0.045 if bone.name in ("Hips", "Spine", "Chest") else (0.07 if bone.name == "Head" else 0.03)
        if bone.name in ("Hips", "Chest", "Spine"):
            r = 0.09
        if "Shoulder" in bone.name:
            r = 0.03
        base = len(verts)
        for y, s in ((0.0, r), (L, r * 0.75)):
            for x, z in ((-s, -s), (s, -s), (s, s), (-s, s)):
                p = m @ np.array([x, y, z, 1.0])
                verts.append(p[:3].tolist())
        quads = [(0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)]
        faces += [tuple(base + i for i in q) for q in quads]
        groups.append((bone.name, list(range(base, base + 8))))
    me = bpy.data.meshes.new(arm_obj.name + "_body")
    me.from_pydata(verts, [], faces)
    me.update()
    ob = bpy.data.objects.new(arm_obj.name + "_body", me)
    context.scene.collection.objects.link(ob)
    for name, idx in groups:
        vg = ob.vertex_groups.new(name=name)
        vg.add(idx, 1.0, "REPLACE")
    mod = ob.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    ob.parent = arm_obj
    ob.color = (0.85, 0.45, 0.25, 1.0)
    return ob


def skeleton_of(arm_obj):
    """The core Skeleton an add-on armature was built from, or None for other rigs."""
    raw = arm_obj.data.get(SKELETON_KEY) if arm_obj is not None and arm_obj.type == "ARMATURE" else None
    return Skeleton.from_dict(json.loads(raw)) if raw else None


def bone_rest_quats(arm_obj, names):
    """Rest orientation of each bone in core axes: A_j = C^T B_j as quaternions (J, 4)."""
    B = np.stack([np.array(arm_obj.data.bones[n].matrix_local)[:3, :3] for n in names])
    return quat.from_matrix(np.einsum("ji,njk->nik", CORE_TO_BLENDER, B))


def linear_enum():
    global _LINEAR
    if _LINEAR is None:
        _LINEAR = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    return _LINEAR


def write_fcurve(channelbag, data_path, index, frames, values, group):
    """Bulk-write one F-curve (LINEAR keys at `frames`)."""
    fc = channelbag.fcurves.new(data_path, index=index, group_name=group)
    n = len(frames)
    fc.keyframe_points.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    fc.keyframe_points.foreach_set("co", co)
    fc.keyframe_points.foreach_set("interpolation", np.full(n, linear_enum(), dtype=np.int32))
    fc.update()
    return fc


def new_action(id_obj, name, id_type="OBJECT"):
    """A fresh action with a slot for id_obj (never reuses an existing action)."""
    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type=id_type, name=id_obj.name)
    return action, slot, action_ensure_channelbag_for_slot(action, slot)


def assign_action(id_obj, action):
    ad = id_obj.animation_data or id_obj.animation_data_create()
    ad.action = action
    if ad.action_slot is None and len(action.slots):
        ad.action_slot = action.slots[0]


def bake_motion(context, arm_obj, motion, start_frame=None, assign=True):
    """Write a Motion as a new action on an add-on armature, at the scene's fps; returns the action."""
    scene = context.scene
    skel = skeleton_of(arm_obj)
    if skel is None:
        raise ValueError(f"{arm_obj.name} is not a dance_synth armature")
    fps = scene_fps(scene)
    start = scene.frame_start if start_frame is None else start_frame
    rot, root, contacts = retime.resample(motion.local_rot, motion.root_pos, motion.fps, fps, motion.contacts)
    n = rot.shape[0]
    frames = (start + np.arange(n)).astype(np.float32)
    names = list(skel.names)
    qA = bone_rest_quats(arm_obj, names)                       # (J, 4)
    basis = quat.mul(quat.mul(quat.inv(qA)[None], rot), qA[None])  # (n, J, 4) bone-space rotations
    basis = quat.continuity(basis, axis=0)
    rest_head = np.array(arm_obj.data.bones[names[0]].head_local)
    B0 = np.array(arm_obj.data.bones[names[0]].matrix_local)[:3, :3]
    loc = (to_blender(root) - rest_head) @ B0                   # B0^T (p - head) per frame
    action, slot, cbag = new_action(arm_obj, motion.name)
    for j, name in enumerate(names):
        dp = f'pose.bones["{name}"].rotation_quaternion'
        for k in range(4):
            write_fcurve(cbag, dp, k, frames, basis[:, j, k], name)
    for k in range(3):
        write_fcurve(cbag, f'pose.bones["{names[0]}"].location', k, frames, loc[:, k], names[0])
    action[ACTION_KEY] = json.dumps({"style": motion.style, "seed": motion.seed, "take": motion.take + 1,
                                     "fps": fps, "model_fps": motion.fps, "start_frame": int(start),
                                     "frames": int(n), "armature": arm_obj.name, **motion.info})
    action["dance_contacts"] = contacts.astype(np.float64).ravel().tolist()
    # every take is kept in the file (the take list switches between them); without a fake user,
    # the takes not assigned to the armature would be dropped on save
    action.use_fake_user = True
    if assign:
        assign_action(arm_obj, action)
    return action


def read_motion(arm_obj, action):
    """Back from a baked action: (local_rot (n, J, 4) core, root_pos (n, 3) core, contacts, fps, start).

    Reads the F-curves themselves, so edits the animator made to the keys are respected.
    """
    from bpy_extras.anim_utils import action_get_channelbag_for_slot
    skel = skeleton_of(arm_obj)
    info = json.loads(action[ACTION_KEY])
    slot = action.slots[0]
    cbag = action_get_channelbag_for_slot(action, slot)
    names = list(skel.names)
    n = info["frames"]

    def values(dp, k):
        fc = cbag.fcurves.find(dp, index=k)
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        frames = np.arange(info["start_frame"], info["start_frame"] + n, dtype=np.float64)
        return np.interp(frames, co[0::2], co[1::2])

    basis = np.stack([np.stack([values(f'pose.bones["{nm}"].rotation_quaternion', k) for k in range(4)], -1)
                      for nm in names], axis=1)
    qA = bone_rest_quats(arm_obj, names)
    rot = quat.normalize(quat.mul(quat.mul(qA[None], basis), quat.inv(qA)[None]))
    loc = np.stack([values(f'pose.bones["{names[0]}"].location', k) for k in range(3)], -1)
    rest_head = np.array(arm_obj.data.bones[names[0]].head_local)
    B0 = np.array(arm_obj.data.bones[names[0]].matrix_local)[:3, :3]
    root = to_core(loc @ B0.T + rest_head)
    contacts = np.asarray(action.get("dance_contacts", []), dtype=np.float64)
    contacts = contacts.reshape(-1, 2) if contacts.size == 2 * n else np.zeros((n, 2))
    return skel, rot, root, contacts, info["fps"], info["start_frame"]
