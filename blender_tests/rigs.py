"""Target rigs built inside Blender for the retarget tests (not hand-made fixtures only)."""
import math
import os

import bpy
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "..", "shared", "data")

# Mixamo's standard skeleton (names, parents), rest pose built in code: T-pose or A-pose.
MIXAMO = [("Hips", None), ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Neck", "Spine2"),
          ("Head", "Neck"), ("HeadTop_End", "Head")]
for s in ("Left", "Right"):
    MIXAMO += [(f"{s}Shoulder", "Spine2"), (f"{s}Arm", f"{s}Shoulder"), (f"{s}ForeArm", f"{s}Arm"),
               (f"{s}Hand", f"{s}ForeArm"), (f"{s}HandMiddle1", f"{s}Hand")]
for s in ("Left", "Right"):
    MIXAMO += [(f"{s}UpLeg", "Hips"), (f"{s}Leg", f"{s}UpLeg"), (f"{s}Foot", f"{s}Leg"),
               (f"{s}ToeBase", f"{s}Foot"), (f"{s}Toe_End", f"{s}ToeBase")]


def mixamo_heads(arm_angle_deg=0.0, scale=1.1):
    """Joint heads (Blender Z-up, facing -Y) of a Mixamo-proportioned body; arms lowered by the angle."""
    a = math.radians(arm_angle_deg)
    h = {"Hips": (0, 0, 1.0), "Spine": (0, 0, 1.1), "Spine1": (0, 0, 1.22), "Spine2": (0, 0, 1.35),
         "Neck": (0, 0, 1.52), "Head": (0, 0, 1.62), "HeadTop_End": (0, 0, 1.8)}
    for s, x in (("Left", 1), ("Right", -1)):
        sh = np.array([x * 0.05, 0, 1.48])
        arm = np.array([x * 0.17, 0, 1.48])
        d = np.array([x * math.cos(a), 0, -math.sin(a)])
        h[f"{s}Shoulder"] = tuple(sh)
        h[f"{s}Arm"] = tuple(arm)
        h[f"{s}ForeArm"] = tuple(arm + 0.27 * d)
        h[f"{s}Hand"] = tuple(arm + 0.52 * d)
        h[f"{s}HandMiddle1"] = tuple(arm + 0.61 * d)
        h[f"{s}UpLeg"] = (x * 0.09, 0, 0.95)
        h[f"{s}Leg"] = (x * 0.09, -0.01, 0.52)
        h[f"{s}Foot"] = (x * 0.09, 0.02, 0.09)
        h[f"{s}ToeBase"] = (x * 0.09, -0.12, 0.02)
        h[f"{s}Toe_End"] = (x * 0.09, -0.2, 0.02)
    return {k: np.array(v) * scale for k, v in h.items()}


def build_mixamo(context, name="MixamoRig", arm_angle_deg=0.0, prefix="mixamorig:", rotation_mode="QUATERNION"):
    heads = mixamo_heads(arm_angle_deg)
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    context.scene.collection.objects.link(obj)
    context.view_layer.objects.active = obj
    children = {}
    for n, p in MIXAMO:
        children.setdefault(p, []).append(n)
    with context.temp_override(active_object=obj, object=obj):
        bpy.ops.object.mode_set(mode="EDIT")
        for n, p in MIXAMO:
            eb = arm.edit_bones.new(prefix + n)
            eb.head = heads[n].tolist()
            kids = children.get(n)
            tail = heads[kids[0]] if kids else heads[n] + (heads[n] - heads[p]) * 0.3
            if n == "Hips":
                tail = heads["Spine"]
            eb.tail = tail.tolist()
            if p:
                eb.parent = arm.edit_bones[prefix + p]
        bpy.ops.object.mode_set(mode="OBJECT")
    context.view_layer.update()
    for pb in obj.pose.bones:
        pb.rotation_mode = rotation_mode
    return obj


def build_metarig(context):
    import addon_utils
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    obj = context.active_object
    obj.name = "metarig"
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def build_rigify(context):
    """Blender's human metarig generated into a Rigify rig (rigify_generate, ~10 s here)."""
    meta = build_metarig(context)
    context.view_layer.objects.active = meta
    meta.select_set(True)
    before = set(bpy.data.objects)
    bpy.ops.pose.rigify_generate()       # rigify asserts the new rig becomes active: no context override
    rig = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
    rig.name = "RigifyRig"
    bpy.data.objects.remove(meta)         # only the generated rig remains as a target
    return rig


def import_bvh_rig(context):
    """The CMU salsa rig from ../shared/data through Blender's own BVH importer (None without the data)."""
    import gzip
    import tempfile
    src = os.path.join(DATA, "cmu_salsa", "60", "60_02_scaled.bvh.gz")
    if not os.path.exists(src):
        return None
    tmp = os.path.join(tempfile.mkdtemp(), "60_02.bvh")
    with gzip.open(src, "rt") as f, open(tmp, "w") as g:
        g.write(f.read())
    bpy.ops.import_anim.bvh(filepath=tmp, target="ARMATURE", rotate_mode="NATIVE", use_fps_scale=False,
                            update_scene_duration=False, axis_forward="-Z", axis_up="Y")
    obj = context.active_object
    obj.animation_data_clear()   # the rig, not its mocap: the retarget writes a new action
    obj.name = "SalsaBVH"
    return obj
