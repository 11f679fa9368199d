"""Retargeting onto rigs built in Blender: Mixamo-named (T- and A-pose, quaternion and Euler),
Blender's human metarig, and a rig imported from ../shared/data with Blender's BVH importer."""
import json

import bpy
import numpy as np
import pytest

import rigs

RIGS = ["mixamo_T", "mixamo_A_euler", "metarig", "rigify", "bvh_salsa"]


@pytest.fixture(scope="module")
def dance():
    """One generated take shared by the rig tests (module scope: rigify is enabled once)."""
    import dance_synth_addon
    from dance_synth_addon import dance_scene
    bpy.ops.wm.read_factory_settings(use_empty=True)
    dance_synth_addon.register()
    ctx = bpy.context
    arm, acts = dance_scene.generate(ctx, dance_scene.GenerateParams(style="salsa", seconds=5.0, seed=2,
                                                                   use_melody=False, foot_lock=False))
    yield arm, acts[0]
    dance_synth_addon.unregister()


def build(kind):
    ctx = bpy.context
    if kind == "mixamo_T":
        return rigs.build_mixamo(ctx, "MixT", 0.0)
    if kind == "mixamo_A_euler":
        return rigs.build_mixamo(ctx, "MixA", 45.0, rotation_mode="XYZ")
    if kind == "metarig":
        return rigs.build_metarig(ctx)
    if kind == "rigify":
        return rigs.build_rigify(ctx)
    rig = rigs.import_bvh_rig(ctx)
    if rig is None:
        pytest.skip("../shared/data is not on this machine (the BVH rig comes from it)")
    return rig


def measure(arm, rig, act):
    """Mean distance of target hands/feet from the source's scaled trajectory (fraction of leg),
    the feet seen from their hip joints, worst frame over the bound the rig's thigh and shin
    lengths put on it ("feet_over_bound"), lowest target foot point above the floor, mean speed of
    the balls of the feet (toe heads; the ankles without toe bones) between two contact frames,
    which the clean-up pins."""
    from dance_synth_addon import bake
    info = json.loads(act["dance_synth_retarget"])
    mp, s = info["map"], info["scale"]
    ctx = bpy.context
    H = bake.rest_floor_offset(bake.skeleton_of(arm))
    src_rest = bake.to_blender(np.array([0.0, H, 0.0]))
    tgt_rest = np.array(rig.matrix_world @ rig.data.bones[mp["Hips"]].head_local)
    bl = rig.data.bones
    leg = (np.linalg.norm(np.array(bl[mp["LeftLeg"]].head_local) - np.array(bl[mp["LeftUpLeg"]].head_local))
           + np.linalg.norm(np.array(bl[mp["LeftFoot"]].head_local) - np.array(bl[mp["LeftLeg"]].head_local)))
    leg *= rig.matrix_world.to_scale()[0]
    from dance_synth_addon import retarget as R
    from dance_synth_addon.core.retarget import rig_floor
    floor = rig_floor(R.rig_description(rig), mp) + rig.matrix_world.translation[2]
    vs = (tgt_rest[2] - floor) / H
    contacts = np.asarray(act["dance_contacts"]).reshape(-1, 2)
    start = info["start_frame"]
    traj = {j: ([], []) for j in ("LeftHand", "RightHand", "LeftFoot", "RightFoot")}
    # arms: the hand relative to its shoulder, source scaled by the arm-length ratio, so a rig whose
    # arms are long for its legs is not counted as an error of the transfer
    sb = arm.data.bones

    def chain(bones, names):
        return sum(np.linalg.norm(np.array(bones[b].head_local) - np.array(bones[a].head_local))
                   for a, b in zip(names, names[1:]))
    arm_ratio = {}
    for side in ("Left", "Right"):
        names = [side + n for n in ("Arm", "ForeArm", "Hand")]
        arm_ratio[side] = chain(bl, [mp[n] for n in names]) * rig.matrix_world.to_scale()[0] / (
            chain(sb, names) * arm.matrix_world.to_scale()[0])
    rel = {j: ([], []) for j in ("LeftHand", "RightHand")}
    # a foot seen from its hip joint is the sum of the thigh and shin vectors; copied directions
    # leave it off the scaled dance's by at most the sum of |target segment - scale x dance segment|
    ws, wt = arm.matrix_world.to_scale()[0], rig.matrix_world.to_scale()[0]
    bound = {}
    for side in ("Left", "Right"):
        names = [side + n for n in ("UpLeg", "Leg", "Foot")]
        bound[side] = sum(abs(np.linalg.norm(np.array(bl[mp[b]].head_local) - np.array(bl[mp[a]].head_local)) * wt
                              - s * ws * np.linalg.norm(np.array(sb[b].head_local) - np.array(sb[a].head_local)))
                          for a, b in zip(names, names[1:]))
    from_hip = {j: [] for j in ("LeftFoot", "RightFoot")}
    low, balls, dance_balls = [], [], []
    for f in range(len(contacts)):
        ctx.scene.frame_set(start + f)
        for j in ("LeftHand", "RightHand", "LeftFoot", "RightFoot"):
            sp = np.array(arm.matrix_world @ arm.pose.bones[j].head)
            tp = np.array(rig.matrix_world @ rig.pose.bones[mp[j]].head)
            want = tgt_rest + s * (sp - src_rest)
            want[2] = floor + vs * sp[2]              # heights scale with the rig's hips height
            traj[j][0].append(want)
            traj[j][1].append(tp)
        for j in ("LeftHand", "RightHand"):
            sh = j.replace("Hand", "Arm")
            src = np.array(arm.matrix_world @ arm.pose.bones[j].head) - np.array(arm.matrix_world @ arm.pose.bones[sh].head)
            tgt = np.array(rig.matrix_world @ rig.pose.bones[mp[j]].head) - np.array(rig.matrix_world @ rig.pose.bones[mp[sh]].head)
            rel[j][0].append(arm_ratio[j[:-4]] * src)
            rel[j][1].append(tgt)
        for j in from_hip:
            hip = j.replace("Foot", "UpLeg")
            sp = np.array(arm.matrix_world @ arm.pose.bones[j].head) - np.array(arm.matrix_world @ arm.pose.bones[hip].head)
            tp = np.array(rig.matrix_world @ rig.pose.bones[mp[j]].head) - np.array(rig.matrix_world @ rig.pose.bones[mp[hip]].head)
            from_hip[j].append(np.linalg.norm(tp - s * sp))
        feet = [np.array(rig.matrix_world @ rig.pose.bones[mp[n]].head) for n in ("LeftFoot", "RightFoot")]
        balls.append([np.array(rig.matrix_world @ rig.pose.bones[mp[side + "Toe"]].head) if side + "Toe" in mp else f
                      for side, f in zip(("Left", "Right"), feet)])
        dance_balls.append([np.array(arm.matrix_world @ arm.pose.bones[side + "Toe"].head) for side in ("Left", "Right")])
        toes = [np.array(rig.matrix_world @ rig.pose.bones[mp[n]].tail) for n in ("LeftToe", "RightToe") if n in mp]
        low.append(min(p[2] for p in feet + toes))
    balls = np.array(balls)                         # (T, 2, 3)
    fps = bake.scene_fps(ctx.scene)
    v = np.linalg.norm(np.diff(balls[:, :, :2], axis=0), axis=-1) * fps
    dv = np.linalg.norm(np.diff(np.array(dance_balls)[:, :, :2], axis=0), axis=-1) * fps
    c = (contacts[1:] > 0.5) & (contacts[:-1] > 0.5)   # moving from one contact frame to the next
    def err(joints, centred):
        e = []
        for j in joints:
            want, got = np.array(traj[j][0]), np.array(traj[j][1])
            if centred:  # the path's shape: remove the constant offset the rig's proportions cause
                want, got = want - want.mean(0), got - got.mean(0)
            e.append(np.linalg.norm(got - want, axis=-1).mean())
        return float(np.mean(e)) / leg
    hands, feet = ("LeftHand", "RightHand"), ("LeftFoot", "RightFoot")
    arms = float(np.mean([np.linalg.norm(np.array(rel[j][1]) - np.array(rel[j][0]), axis=-1).mean() for j in hands])) / leg
    feet_hip = max(float(np.max(from_hip[j])) - bound[j[:-4]] for j in feet) / leg   # worst frame over its bound
    return {"arms": arms, "hands": err(hands, True), "feet": err(feet, True), "hands_abs": err(hands, False), "feet_abs": err(feet, False),
            "feet_over_bound": feet_hip, "feet_bound": max(bound.values()) / leg,
            "lowest": float(np.min(low) - floor), "contact_speed": float(v[c].mean()) if c.any() else 0.0,
            "dance_contact_speed": s * float(dv[c].mean()) if c.any() else 0.0}


@pytest.mark.parametrize("kind", RIGS)
def test_retarget_follows_the_dance(dance, kind):
    from dance_synth_addon import retarget
    from dance_synth_addon.core import bonemap
    arm, take = dance
    rig = build(kind)
    preset, mapping = bonemap.detect([b.name for b in rig.data.bones])
    before_actions = set(bpy.data.actions)
    raw = retarget.retarget(bpy.context, arm, rig, mapping, clean_feet=False, action=take)
    m_raw = measure(arm, rig, raw)
    import rig_checks
    dirs = rig_checks.measure(bpy.context.scene, arm, rig, raw)
    print(f"\n{kind}: limb directions off the dancer's by {dirs['limb_mean']:.2f} deg (worst segment "
          f"{dirs['limb_worst_segment']:.2f}), stretch {dirs['stretch']:.4f}")
    clean = retarget.retarget(bpy.context, arm, rig, mapping, clean_feet=True, action=take)
    m_clean = measure(arm, rig, clean)
    print(f"\n{kind} ({preset}): trajectory error / leg length: feet {m_raw['feet']:.3f}, hands {m_raw['hands']:.3f}, "
          f"hands from shoulders with arm-length scaling {m_raw['arms']:.3f} "
          f"(absolute, with the proportion offset: feet {m_raw['feet_abs']:.3f}, hands {m_raw['hands_abs']:.3f}); "
          f"lowest foot point above floor {m_raw['lowest'] * 100:+.1f} cm -> {m_clean['lowest'] * 100:+.1f} cm "
          f"with clean-up; ball speed in contact {m_raw['contact_speed']:.3f} -> {m_clean['contact_speed']:.3f} m/s; "
          f"feet from the hip joints: worst frame {m_raw['feet_over_bound']:+.4f} over the proportions' bound {m_raw['feet_bound']:.3f}")
    assert set(bpy.data.actions) - before_actions == {raw, clean}   # new actions, nothing replaced
    if kind == "rigify":   # the generated rig's deform bones must move too, not just its controls
        assert preset == "rigify"
        bpy.context.scene.frame_set(int(json.loads(raw["dance_synth_retarget"])["start_frame"]) + 40)
        pb = rig.pose.bones
        d = np.array(pb["DEF-hand.L"].head) - np.array(rig.data.bones["DEF-hand.L"].head_local)
        assert np.linalg.norm(d) > 0.05
        for ctl, deform in (("hand_fk.L", "DEF-hand.L"), ("foot_fk.R", "DEF-foot.R"), ("shin_fk.L", "DEF-shin.L")):
            assert np.linalg.norm(np.array(pb[ctl].head) - np.array(pb[deform].head)) < 1e-3, ctl
    # the transfer itself: every limb segment points where the dancer's does (0.65-1.2 deg measured)
    assert dirs["limb_worst_segment"] < 3.0 and dirs["stretch"] < 0.01
    # feet: the whole path follows the dance's (0.009-0.057 of leg; larger the more the rig's thigh
    # and shin differ from the dance's in proportion and the more the knees bend), and seen from the
    # hip joints no frame is further off than the rig's proportions allow
    assert m_raw["feet"] < 0.08
    assert m_raw["feet_over_bound"] < 1e-3
    # hands: the whole-path error scaled by leg length also counts the rig's proportions (the
    # metarig's arms are long for its legs: 6-12 % measured, depending on how much the arms move);
    # the transfer itself is judged on the hand's path from its shoulder, scaled by arm length
    assert m_raw["arms"] < 0.05
    assert m_clean["lowest"] > -0.01                       # no sinking through the floor
    assert m_clean["contact_speed"] < 0.1 * m_raw["contact_speed"]   # pinned balls: 0.03-0.05x measured


def test_rest_pose_aware_t_and_a_pose_agree(dance):
    """The same dance on a T-pose and an A-pose rig puts every mapped bone head in the same place."""
    from dance_synth_addon import retarget
    arm, take = dance
    t = rigs.build_mixamo(bpy.context, "MixT2", 0.0)
    a = rigs.build_mixamo(bpy.context, "MixA2", 45.0, rotation_mode="YXZ")
    retarget.retarget(bpy.context, arm, t, clean_feet=False, action=take)
    retarget.retarget(bpy.context, arm, a, clean_feet=False, action=take)
    worst = 0.0
    for f in (3, 40, 100):
        bpy.context.scene.frame_set(f)
        for pb in t.pose.bones:
            worst = max(worst, float(np.linalg.norm(np.array(pb.head) - np.array(a.pose.bones[pb.name].head))))
    print(f"T-pose vs A-pose target: max head distance {worst * 1000:.3f} mm")
    assert worst < 1e-3


def test_root_motion_on_object_and_unmapped_bones(dance):
    """Bones between mapped ones are keyed at rest (a pose the file had does not remain); leaves
    beyond the map (HeadTop_End, HandMiddle1) are left alone."""
    from dance_synth_addon import retarget
    arm, take = dance
    rig = rigs.build_mixamo(bpy.context, "MixObj", 0.0)
    rig.pose.bones["mixamorig:Spine1"].rotation_quaternion = (0.9, 0.3, 0.0, 0.0)   # a pose left in the file
    act = retarget.retarget(bpy.context, arm, rig, root_motion="OBJECT", clean_feet=False, action=take)
    cb = act.layers[0].strips[0].channelbags[0]
    paths = {fc.data_path for fc in cb.fcurves}
    assert "location" in paths
    assert not any("HeadTop_End" in p or "HandMiddle1" in p for p in paths)
    bpy.context.scene.frame_set(60)
    q = np.array(rig.pose.bones["mixamorig:Spine1"].rotation_quaternion)
    assert np.allclose(np.abs(q), [1, 0, 0, 0], atol=1e-6)
    bpy.context.scene.frame_set(120)
    assert np.linalg.norm(np.array(rig.location)[:2]) > 1e-3      # the object travels


def test_missing_bone_is_named(dance):
    from dance_synth_addon import retarget
    from dance_synth_addon.core.errors import InputError
    arm, take = dance
    rig = rigs.build_mixamo(bpy.context, "MixBad", 0.0)
    mapping = {"Hips": "mixamorig:Hips", "LeftArm": "mixamorig:LeftArm"}
    with pytest.raises(InputError, match="lacks required dance joints: LeftForeArm"):
        retarget.retarget(bpy.context, arm, rig, mapping, action=take)
    full = dict(__import__("dance_synth_addon.core.bonemap", fromlist=["x"]).detect([b.name for b in rig.data.bones])[1])
    full["LeftHand"] = "mixamorig:NoSuchHand"
    with pytest.raises(InputError, match="no bone LeftHand -> mixamorig:NoSuchHand"):
        retarget.retarget(bpy.context, arm, rig, full, action=take)


def test_bone_map_ui_detect_save_load(dance, tmp_path):
    arm, take = dance
    s = bpy.context.scene.dance_synth
    s.armature = arm
    s.target_rig = rigs.build_mixamo(bpy.context, "MixUI", 0.0, prefix="")   # no prefix: fuzzy or lafan
    assert bpy.ops.dance_synth.bone_map_detect() == {"FINISHED"}
    got = {it.source: it.target for it in s.bone_map}
    assert got["LeftUpLeg"] == "LeftUpLeg" and got["Chest"] in ("Spine2", "Spine1")
    s.bone_map[0].target = "Hips"
    p = str(tmp_path / "mine.json")
    assert bpy.ops.dance_synth.bone_map_save(filepath=p) == {"FINISHED"}
    s.bone_map.clear()
    assert bpy.ops.dance_synth.bone_map_load(filepath=p) == {"FINISHED"}
    assert {it.source: it.target for it in s.bone_map if it.target} == {k: v for k, v in got.items() if v}
    assert bpy.ops.dance_synth.retarget() == {"FINISHED"}


def test_clean_feet_pins_or_glides_as_the_take_pin_strength_says(dance):
    """Clean Feet reads the take's pin_strength: a take whose lock kept part of its feet's glide
    (marked 0.5, as waltz and rumba are) has the target's balls glide as the dance's own do, scaled
    to the rig, still planted on its floor; a take marked 1 has them pinned. (The take is generated
    without its own lock, so its feet drift far.)"""
    from dance_synth_addon import bake, retarget
    from dance_synth_addon.core import bonemap
    arm, take = dance
    rig = build(RIGS[0])
    _, mapping = bonemap.detect([b.name for b in rig.data.bones])
    info = json.loads(take[bake.ACTION_KEY])
    got = {}
    try:
        for pin in (1.0, 0.5):
            take[bake.ACTION_KEY] = json.dumps(dict(info, pin_strength=pin))
            got[pin] = measure(arm, rig, retarget.retarget(bpy.context, arm, rig, mapping, clean_feet=True,
                                                           action=take))
    finally:
        take[bake.ACTION_KEY] = json.dumps(info)
    dance_speed = got[0.5]["dance_contact_speed"]
    print(f"\nball speed in contact: pin 1 {got[1.0]['contact_speed']:.3f}, pin 0.5 {got[0.5]['contact_speed']:.3f}, "
          f"the dance's, scaled {dance_speed:.3f} m/s")
    assert got[1.0]["contact_speed"] < 0.1 * dance_speed
    assert abs(got[0.5]["contact_speed"] - dance_speed) < 0.1 * dance_speed
    assert min(got[p]["lowest"] for p in got) > -0.005        # planted on the floor either way (raw: -7.9 cm)
