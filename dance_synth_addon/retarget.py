"""Retarget a dance take onto the animator's rig: a new action on the target with its own rotation
modes, root motion on the hips bone or the armature object, optional foot clean-up. The rig is
read in world space (its object transform and parents are part of it); the math is
core/retarget.py, the bone maps core/bonemap.py, the panel and operators ui.py and ops.py."""
import json

import numpy as np
from mathutils import Quaternion

from . import bake
from .core import bonemap, quat
from .core import retarget as rt
from .core.errors import InputError

RESULT_KEY = "dance_synth_retarget"
TILT_WARN_DEG = 30.0       # a rig whose rest pose leans more than this is told so


def _orthonormal(m):
    """The rotation nearest a 3x3 matrix (object scale, even non-uniform, removed)."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    return r if np.linalg.det(r) > 0 else u @ np.diag([1.0, 1.0, -1.0]) @ vt


def object_rotation(rig_obj):
    """The rotation of the armature object in the world (Blender axes), its scale removed."""
    return _orthonormal(np.array(rig_obj.matrix_world)[:3, :3])


def rig_description(rig_obj, follows=None, R=None):
    """The target's rest pose in world space as a core TargetRig (bones parents-first, core axes).
    A preset's 'parents' (bonemap.rig_extras; pass them as `follows` if already known) replace the
    hierarchy parent of constraint-driven controls. R: object_rotation(rig_obj), if already known."""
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
    M = np.array(rig_obj.matrix_world)

    def world(points):
        p = np.asarray(points, np.float64)
        return p @ M[:3, :3].T + M[:3, 3]
    heads = bake.to_core(world([b.head_local for b in order]))
    tails = rt.plausible_tails(heads, bake.to_core(world([b.tail_local for b in order])), parents)
    R = object_rotation(rig_obj) if R is None else R
    C = bake.CORE_TO_BLENDER
    rest = np.einsum("ji,njk->nik", C, np.array([R @ np.array(b.matrix_local)[:3, :3] for b in order]))
    return rt.TargetRig(names, parents, heads, tails, rest)


def mapping_from_settings(s, rig_obj):
    """The UI list's map if it has entries, else the auto-detected one."""
    if len(s.bone_map):
        return {it.source: it.target for it in s.bone_map if it.target}
    return bonemap.detect([b.name for b in rig_obj.data.bones])[1]


def fill_settings(s, mapping, preset_name, rig_obj=None):
    """The panel's bone map list from a map (a preset's alternatives resolved on rig_obj)."""
    if rig_obj is not None:
        mapping = {**mapping, **bonemap.resolve(mapping, [b.name for b in rig_obj.data.bones])}
    s.bone_map.clear()
    for j in rt_joint_names():
        it = s.bone_map.add()
        v = mapping.get(j, "")
        it.source, it.target = j, (v if isinstance(v, str) else v[0])
    s.bone_map_preset = preset_name


def rt_joint_names():
    from .core.skeleton import JOINT_NAMES
    return JOINT_NAMES


def set_report(s, lines):
    """Keep [(level, message)] for the panel to show (warnings in the panel, not only the status bar);
    returns the warnings' messages, for the operator's own report."""
    s.retarget_report = json.dumps(lines)
    return [m for lv, m in lines if lv == "WARNING"]


def _euler_keys(quats, mode):
    """Euler keys in Blender's own convention, each compatible with the one before (no flips)."""
    out = np.zeros((len(quats), 3))
    prev = None
    for t, q in enumerate(quats):
        e = Quaternion(q).to_euler(mode, prev) if prev is not None else Quaternion(q).to_euler(mode)
        out[t] = e
        prev = e
    return out


def _write_rotation(cbag, pb, q, frames):
    bn = pb.name
    if pb.rotation_mode == "QUATERNION":
        for k in range(4):
            bake.write_fcurve(cbag, f'pose.bones["{bn}"].rotation_quaternion', k, frames, q[:, k], bn)
    elif pb.rotation_mode == "AXIS_ANGLE":
        angle, axis = quat.to_axis_angle(q)
        vals = np.column_stack([angle, axis])
        for k in range(4):
            bake.write_fcurve(cbag, f'pose.bones["{bn}"].rotation_axis_angle', k, frames, vals[:, k], bn)
    else:
        e = _euler_keys(q, pb.rotation_mode)
        for k in range(3):
            bake.write_fcurve(cbag, f'pose.bones["{bn}"].rotation_euler', k, frames, e[:, k], bn)


def retarget(context, dance_arm, rig_obj, mapping=None, root_motion="BONE", clean_feet=True, action=None,
             report=None):
    """Write the dance armature's take (its active action, or `action`) onto rig_obj as a new action.
    report: a list that receives (level, message) pairs: what was unmapped, switched or guessed."""
    report = [] if report is None else report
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
        preset, mapping = bonemap.detect(names)
        report += [r for r in bonemap.report(preset, mapping, names) if r[0] == "WARNING"]
    bonemap.check(mapping, names)
    skel, rot, root, contacts, fps, start = bake.read_motion(dance_arm, action)
    switches, follows = bonemap.rig_extras(names)     # once, for the transfer and the keyed switches
    R = object_rotation(rig_obj)
    rig = rig_description(rig_obj, follows, R).subset(mapping.values())
    # the body's up and facing snap to the world's axes or the armature's own (a rig under a turned
    # empty, or lying as an importer left it)
    axes = np.concatenate([np.eye(3), bake.to_core(R.T)])
    info = json.loads(action[bake.ACTION_KEY])
    # a take whose foot lock left part of the model's glide (waltz, rumba): the target glides as it does
    res = rt.retarget(skel, rot, root, rig, mapping, contacts=contacts, clean_feet=clean_feet, axes=axes,
                      glide=float(info.get("pin_strength", 1.0)) < 1.0)
    if res.tilt > TILT_WARN_DEG:
        report.append(("WARNING", f"{rig_obj.name}'s rest pose leans {res.tilt:.0f} degrees from world up; "
                                  "the dance follows the rig's own up"))
    frames = (start + np.arange(rot.shape[0])).astype(np.float32)
    new, slot, cbag = bake.new_action(rig_obj, f"{action.name}_{rig_obj.name}")
    # every bone the transfer placed: the mapped ones and those between them (at rest relative to
    # their parent), so a pose left in the file (an importer's T-pose) does not remain on them
    for i, bn in enumerate(rig.names):
        if bn in rig_obj.pose.bones:
            _write_rotation(cbag, rig_obj.pose.bones[bn], res.basis[:, i], frames)
    unmapped = [bn for bn in rig.names if bn not in set(mapping.values())]
    if unmapped:
        report.append(("INFO", f"{len(unmapped)} bones between mapped ones keyed at rest: {', '.join(unmapped[:6])}"
                               + (" ..." if len(unmapped) > 6 else "")))
    # rig switches the transfer relies on (Rigify: FK on, limbs follow the torso), keyed in the
    # new action so the rig's own settings stay untouched; a rig saved in IK mode is switched here
    for bn, kv in switches.items():
        for prop, value in kv.items():
            pb = rig_obj.pose.bones[bn]
            if prop in pb.keys():
                if prop == "IK_FK" and float(pb[prop]) != value:
                    report.append(("WARNING", f"{bn} was in IK mode; the new action keys it to FK ({prop} = {value:g})"))
                bake.write_fcurve(cbag, f'pose.bones["{bn}"]["{prop}"]', 0, frames[[0, -1]],
                                  np.full(2, value, np.float32), bn)
    rest = [b for b in bonemap.rest_controls(names) if b not in set(rig.names)]
    ends = frames[[0, -1]]
    for bn in rest:
        pb = rig_obj.pose.bones[bn]
        _write_rotation(cbag, pb, np.tile(quat.identity(), (2, 1)), ends)
        for k in range(3):
            bake.write_fcurve(cbag, f'pose.bones["{bn}"].location', k, ends, np.zeros(2, np.float32), bn)
            bake.write_fcurve(cbag, f'pose.bones["{bn}"].scale', k, ends, np.ones(2, np.float32), bn)
    if rest:
        report.append(("INFO", f"{len(rest)} controls keyed at rest ({', '.join(rest[:4])}{' ...' if len(rest) > 4 else ''})"))
    _write_root(cbag, rig_obj, mapping["Hips"], bake.to_blender(res.hips_pos), frames, root_motion)
    new[RESULT_KEY] = json.dumps({"source_action": action.name, "rig": rig_obj.name, "map": mapping,
                                  "root_motion": root_motion, "clean_feet": bool(clean_feet),
                                  "scale": res.scale, "fps": fps, "start_frame": int(start),
                                  "rig_tilt_deg": res.tilt, "rig_facing_deg": res.facing,
                                  "style": info.get("style"), "seed": info.get("seed")})
    new["dance_contacts"] = contacts.ravel().tolist()
    new.use_fake_user = True
    bake.assign_action(rig_obj, new)
    if rig_obj.animation_data.action_slot is None or rig_obj.animation_data.action != new:
        rig_obj.animation_data.action = new
        rig_obj.animation_data.action_slot = slot
    return new


def _write_root(cbag, rig_obj, hips_name, hips_world, frames, root_motion):
    """Root translation from the hips head's world path (Blender axes): pose location in the hips
    bone's rest frame (its parents stay at rest), in armature units; with root_motion OBJECT, the
    horizontal part on the object instead, through its parents' transform."""
    hb = rig_obj.data.bones[hips_name]
    M = np.array(rig_obj.matrix_world)
    Minv = np.linalg.inv(M)
    head = np.array(hb.head_local)
    Bl = np.array(hb.matrix_local)[:3, :3]
    rest_world = M[:3, :3] @ head + M[:3, 3]
    delta_world = hips_world - rest_world
    if root_motion == "OBJECT":
        horiz = delta_world * np.array([1.0, 1.0, 0.0])
        chain = M @ np.linalg.inv(np.array(rig_obj.matrix_basis))     # parents x parent inverse
        obj_loc = np.array(rig_obj.location) + horiz @ np.linalg.inv(chain[:3, :3]).T
        for k in range(3):
            bake.write_fcurve(cbag, "location", k, frames, obj_loc[:, k], "Object Transforms")
        delta_world = delta_world - horiz
    loc = (delta_world @ Minv[:3, :3].T) @ Bl                  # world offset -> armature -> bone rest frame
    for k in range(3):
        bake.write_fcurve(cbag, f'pose.bones["{hb.name}"].location', k, frames, loc[:, k], hb.name)


