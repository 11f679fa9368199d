"""How well a retargeted rig follows the dancer, in world space (shared by test_retarget_imported
and benchmarks/retarget_rigs.py): body tilt, limb directions (in the rig's own facing), feet on
the rig's floor, bone stretch."""
import json
import math

import numpy as np

SEGMENTS = (("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"), ("RightArm", "RightForeArm"),
            ("RightForeArm", "RightHand"), ("LeftUpLeg", "LeftLeg"), ("LeftLeg", "LeftFoot"),
            ("RightUpLeg", "RightLeg"), ("RightLeg", "RightFoot"))


def _angle(a, b):
    c = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _tilt(v):
    return np.degrees(np.arccos(np.clip(v[..., 2] / (np.linalg.norm(v, axis=-1) + 1e-12), -1.0, 1.0)))


def measure(scene, dance_arm, rig, action, every=3):
    """-> dict of the issue's checks over every `every`-th frame of the retargeted take."""
    info = json.loads(action["dance_synth_retarget"])
    mp = info["map"]
    phi = math.radians(info["rig_facing_deg"])
    Rz = np.array([[math.cos(phi), -math.sin(phi), 0.0], [math.sin(phi), math.cos(phi), 0.0], [0.0, 0.0, 1.0]])
    M = np.array(rig.matrix_world)

    def wp(p):
        return M[:3, :3] @ np.array(p) + M[:3, 3]
    feet = [(mp[s + "Foot"], mp.get(s + "Toe")) for s in ("Left", "Right")]
    bones = rig.data.bones

    def cap(n):
        """A bone's tail no farther than its head from its parent's head (core.retarget.plausible_tails:
        importers guess tails; glTF stores none)."""
        b = bones[n]
        return np.linalg.norm(wp(b.head_local) - wp(b.parent.head_local)) if b.parent else np.inf

    def tip(head, tail, n):
        d = tail - head
        ln = np.linalg.norm(d)
        return head + d * min(1.0, cap(n) / max(ln, 1e-12))

    def foot_points(get_head, get_tail):
        out = []
        for foot, toe in feet:
            end = toe or foot
            pts = [get_head(foot)] + ([get_head(toe)] if toe else []) + [tip(get_head(end), get_tail(end), end)]
            out.append(min(p[2] for p in pts))
        return out
    floor = min(foot_points(lambda n: wp(bones[n].head_local), lambda n: wp(bones[n].tail_local)))
    top = max(wp(b.head_local)[2] for b in bones)     # heads: importers guess tails (glTF has none)
    height = top - floor
    deform = [b.name for b in bones if b.use_deform]
    rest_len = {n: np.linalg.norm(wp(bones[n].tail_local) - wp(bones[n].head_local)) for n in deform}
    contacts = np.asarray(action["dance_contacts"]).reshape(-1, 2)
    start = int(info["start_frame"])
    seg_err, tilt_err, lows, touch, stretch = [], [], [], [[], []], 0.0
    dw = np.array(dance_arm.matrix_world)
    for f in range(0, len(contacts), every):
        scene.frame_set(start + f)
        pb, db = rig.pose.bones, dance_arm.pose.bones

        def t_head(n):
            return wp(pb[n].head)

        def d_head(j):
            return dw[:3, :3] @ np.array(db[j].head) + dw[:3, 3]
        seg_err.append([_angle(t_head(mp[b]) - t_head(mp[a]), Rz @ (d_head(b) - d_head(a))) for a, b in SEGMENTS])
        if "Head" in mp:
            tilt_err.append(abs(_tilt(t_head(mp["Head"]) - t_head(mp["Hips"])) - _tilt(d_head("Head") - d_head("Hips"))))
        low = foot_points(t_head, lambda n: wp(pb[n].tail))
        lows.append(min(low))
        for k in range(2):
            if contacts[f, k] > 0.5:
                touch[k].append(low[k] - floor)
        for n in deform:
            if n in pb:
                ln = np.linalg.norm(wp(pb[n].tail) - wp(pb[n].head))
                stretch = max(stretch, abs(ln / max(rest_len[n], 1e-9) - 1.0))
    seg = np.array(seg_err)
    touching = [float(np.mean(t)) / height for t in touch if t]
    return {"preset": info["map"].get("Hips"), "tilt_mean": float(np.mean(tilt_err)) if tilt_err else float("nan"),
            "tilt_max": float(np.max(tilt_err)) if tilt_err else float("nan"),
            "limb_mean": float(seg.mean()), "limb_worst_segment": float(seg.mean(axis=0).max()),
            "lowest": float((min(lows) - floor) / height), "contact_height": float(np.max(touching)) if touching else 0.0,
            "stretch": float(stretch), "height": float(height), "facing": info["rig_facing_deg"],
            "tilt_rig": info["rig_tilt_deg"]}


def dancer_feet(scene, dance_arm, take, every=3):
    """The dancer's own lowest foot point during its contacts (fraction of its height above its
    floor): what a retarget can at best reach."""
    info = json.loads(take["dance_synth"])
    contacts = np.asarray(take["dance_contacts"]).reshape(-1, 2)
    M = np.array(dance_arm.matrix_world)
    pb = dance_arm.pose.bones
    bones = dance_arm.data.bones

    def low(get_head, get_tail, s):
        return min(get_head(s + "Foot")[2], get_head(s + "Toe")[2], get_tail(s + "Toe")[2])
    wp = lambda p: M[:3, :3] @ np.array(p) + M[:3, 3]   # noqa: E731
    floor = min(low(lambda n: wp(bones[n].head_local), lambda n: wp(bones[n].tail_local), s) for s in ("Left", "Right"))
    height = wp(bones["Head"].tail_local)[2] - floor
    touch = [[], []]
    for f in range(0, len(contacts), every):
        scene.frame_set(int(info["start_frame"]) + f)
        for k, s in enumerate(("Left", "Right")):
            if contacts[f, k] > 0.5:
                touch[k].append(low(lambda n: wp(pb[n].head), lambda n: wp(pb[n].tail), s) - floor)
    return {"contact_height": float(max(np.mean(t) for t in touch if t)) / height}
