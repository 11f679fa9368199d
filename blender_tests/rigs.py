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
    heads = {prefix + k: v for k, v in mixamo_heads(arm_angle_deg).items()}
    joints = [(prefix + n, prefix + p if p else None) for n, p in MIXAMO]
    return build_from_heads(context, name, joints, heads, rotation_mode=rotation_mode)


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


# ---- characters as the importers deliver them (FBX / glTF round trips with default import options) ----

def skin_boxes(context, rig_obj, name=None, deform_only=False):
    """A mesh of one box per bone (deform bones only if asked), each skinned 100 % to its bone
    (armature modifier), parented."""
    verts, faces = [], []
    groups = []
    for b in rig_obj.data.bones:
        if deform_only and not b.use_deform:
            continue
        h, t = np.array(b.head_local), np.array(b.tail_local)
        base = len(verts)
        axis = t - h
        n = axis / max(np.linalg.norm(axis), 1e-9)
        u = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        s = 0.12 * np.linalg.norm(axis) + 1e-3
        for p in (h, t):
            for a, c in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(tuple(p + s * (a * u + c * v)))
        faces += [tuple(base + i for i in q) for q in
                  [(0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)]]
        groups.append((b.name, list(range(base, base + 8))))
    me = bpy.data.meshes.new((name or rig_obj.name) + "_body")
    me.from_pydata(verts, [], faces)
    ob = bpy.data.objects.new((name or rig_obj.name) + "_body", me)
    context.scene.collection.objects.link(ob)
    for bn, idx in groups:
        ob.vertex_groups.new(name=bn).add(idx, 1.0, "REPLACE")
    ob.parent = rig_obj
    ob.modifiers.new("Armature", "ARMATURE").object = rig_obj
    return ob


def build_from_heads(context, name, joints, heads, to_data=None, rotation_mode="QUATERNION"):
    """An armature of joints [(name, parent)] at world heads (Blender, metres); to_data maps world
    points into the armature's own data space (the object transform then undoes it)."""
    to_data = to_data or (lambda p: p)
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    context.scene.collection.objects.link(obj)
    context.view_layer.objects.active = obj
    children = {}
    for n, p in joints:
        children.setdefault(p, []).append(n)
    with context.temp_override(active_object=obj, object=obj):
        bpy.ops.object.mode_set(mode="EDIT")
        for n, p in joints:
            eb = arm.edit_bones.new(n)
            kids = [k for k in children.get(n, []) if "Spine" in k or "Neck" in k or "Head" in k] or children.get(n)
            tail = heads[kids[0]] if kids else heads[n] + (heads[n] - heads[p]) * 0.3
            eb.head, eb.tail = to_data(heads[n]).tolist(), to_data(tail).tolist()
            if p:
                eb.parent = arm.edit_bones[p]
        bpy.ops.object.mode_set(mode="OBJECT")
    context.view_layer.update()
    for pb in obj.pose.bones:
        pb.rotation_mode = rotation_mode
    return obj


def mixamo_as_fbx_imports(context, name="MixamoFBX"):
    """A Mixamo character the way Blender's FBX importer delivers a Mixamo file (Y-up, centimetres):
    armature data in Y-up cm, the object rotated 90 degrees about X and scaled 0.01."""
    heads = {"mixamorig:" + k: v for k, v in mixamo_heads().items()}
    joints = [("mixamorig:" + n, "mixamorig:" + p if p else None) for n, p in MIXAMO]
    obj = build_from_heads(context, name, joints, heads, to_data=lambda p: np.array([p[0], p[2], -p[1]]) * 100.0)
    context.view_layer.update()
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    skin_boxes(context, obj)
    return obj


def round_trip(context, obj, fmt, folder):
    """Export obj and its skinned mesh with Blender's exporter, import back with default options;
    returns the imported armature (the originals are removed)."""
    for o in list(bpy.data.objects):
        o.select_set(o == obj or o.parent == obj)
    path = os.path.join(folder, f"{obj.name}.{fmt}")
    if fmt == "fbx":
        bpy.ops.export_scene.fbx(filepath=path, use_selection=True, object_types={"ARMATURE", "MESH"},
                                 add_leaf_bones=False, bake_anim=False)
    else:
        bpy.ops.export_scene.gltf(filepath=path, export_format="GLB", use_selection=True, export_animations=False)
    for o in [obj] + list(obj.children):
        bpy.data.objects.remove(o)
    before = set(bpy.data.objects)
    if fmt == "fbx":
        bpy.ops.import_scene.fbx(filepath=path)
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    new = [o for o in bpy.data.objects if o not in before]
    rig = next(o for o in new if o.type == "ARMATURE")
    return rig


def under_rotated_empty(context, rig, angle_deg=90.0):
    """Parent rig under an empty turned about Z (glTF importers can add such a parent)."""
    e = bpy.data.objects.new(rig.name + "_root", None)
    context.scene.collection.objects.link(e)
    e.rotation_euler = (0.0, 0.0, math.radians(angle_deg))
    context.view_layer.update()
    rig.parent = e
    context.view_layer.update()
    return rig


LAFAN = [("Hips", None), ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Spine3", "Spine2"),
         ("Neck", "Spine3"), ("Neck1", "Neck"), ("Head", "Neck1")]
for _s in ("Left", "Right"):
    LAFAN += [(f"{_s}Shoulder", "Spine3"), (f"{_s}Arm", f"{_s}Shoulder"), (f"{_s}ForeArm", f"{_s}Arm"),
              (f"{_s}Hand", f"{_s}ForeArm")]
for _s in ("Left", "Right"):
    LAFAN += [(f"{_s}UpLeg", "Hips"), (f"{_s}Leg", f"{_s}UpLeg"), (f"{_s}Foot", f"{_s}Leg"),
              (f"{_s}ToeBase", f"{_s}Foot")]


def build_lafan(context, name="LafanRig", facing_deg=0.0):
    """LAFAN-style names (Spine..Spine3, Neck1, LeftToeBase), rest pose turned by facing_deg about Z
    (90: faces +X), the in-between spine and neck bones left posed as an importer's T-pose leaves them."""
    mh = mixamo_heads()
    heads = {"Hips": mh["Hips"], "Spine": mh["Spine"], "Spine1": (mh["Spine"] + mh["Spine1"]) / 2,
             "Spine2": mh["Spine1"], "Spine3": mh["Spine2"], "Neck": mh["Neck"],
             "Neck1": (mh["Neck"] + mh["Head"]) / 2, "Head": mh["Head"]}
    for s in ("Left", "Right"):
        for n in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase"):
            heads[s + n] = mh[s + n]
    c, sn = math.cos(math.radians(facing_deg)), math.sin(math.radians(facing_deg))
    Rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    heads = {k: Rz @ v for k, v in heads.items()}
    obj = build_from_heads(context, name, LAFAN, heads)
    for bn in ("Spine1", "Spine2", "Neck1"):       # the file's pose on bones no preset maps
        obj.pose.bones[bn].rotation_quaternion = (0.996, 0.087, 0.0, 0.0)
    skin_boxes(context, obj)
    return obj


def build_old_rigify(context):
    """A generated Rigify rig made to look like one from Blender 2.9x: FK toes named toe.L / toe.R,
    saved in IK mode, tweak bones posed in the file."""
    rig = build_rigify(context)
    for s in ("L", "R"):
        rig.data.bones[f"toe_fk.{s}"].name = f"toe.{s}"
        for limb in ("upper_arm_parent", "thigh_parent"):
            pb = rig.pose.bones.get(f"{limb}.{s}")
            if pb is not None and "IK_FK" in pb.keys():
                pb["IK_FK"] = 0.0
    for pb in rig.pose.bones:
        if "tweak" in pb.name and not pb.name.startswith(("MCH", "ORG", "DEF")):
            pb.location = (0.0, 0.02, 0.0)
    rig.name = "OldRigify"
    skin_boxes(context, rig, deform_only=True)
    return rig


IMPORTED = ["mixamo_fbx", "mixamo_glb", "glb_under_rotated_empty", "lafan_facing_x_fbx", "old_rigify_ik"]


def imported_character(kind, folder):
    """One of IMPORTED: a skinned character as an importer delivers it (folder: for the files)."""
    ctx = bpy.context
    if kind == "mixamo_fbx":
        return round_trip(ctx, mixamo_as_fbx_imports(ctx, "MixFBX"), "fbx", folder)
    if kind == "mixamo_glb":
        return round_trip(ctx, mixamo_as_fbx_imports(ctx, "MixGLB"), "glb", folder)
    if kind == "glb_under_rotated_empty":
        return under_rotated_empty(ctx, round_trip(ctx, mixamo_as_fbx_imports(ctx, "MixE"), "glb", folder))
    if kind == "lafan_facing_x_fbx":
        return round_trip(ctx, build_lafan(ctx, "LafanX", facing_deg=90.0), "fbx", folder)
    if kind == "old_rigify_ik":
        return build_old_rigify(ctx)
    raise ValueError(kind)
