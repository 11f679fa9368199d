"""The rig's own frame (core/retarget.rig_frame): a body that leans a degree or two, as real rigs'
heads sit ahead of their feet, still dances on a level floor; a rig lying or turned as an importer
or a parent left it is read along its own axes."""
import numpy as np
import pytest

from dance_synth_addon.core import quat
from dance_synth_addon.core.retarget import TargetRig, retarget, rig_floor, rig_frame, world_positions
from dance_synth_addon.core.skeleton import Skeleton

MAPPING = {n: n for n in Skeleton.default().names}
UPPER = ("Spine", "Chest", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
         "RightShoulder", "RightArm", "RightForeArm", "RightHand")


def leaning_rig(lean_m=0.04, turn=None):
    """The dance skeleton as a target rig (rest = identity), everything above the hips moved
    lean_m forward (0.04 m: the head 1.4 degrees ahead of the feet), then turned by quaternion turn."""
    skel = Skeleton.default()
    heads = skel.rest_positions().copy()
    tails = heads.copy()
    for i, n in enumerate(skel.names):
        kids = [k for k, p in enumerate(skel.parents) if p == i]
        tails[i] = heads[kids[0]] if kids else heads[i] + skel.tips.get(n, np.array([0.0, 0.05, 0.0]))
    for i, n in enumerate(skel.names):
        if n in UPPER:
            heads[i, 2] += lean_m
            tails[i, 2] += lean_m
    rig = TargetRig(list(skel.names), np.array(skel.parents), heads, tails, np.tile(np.eye(3), (len(heads), 1, 1)))
    return rig if turn is None else rig.rotated(turn)


def walk(skel, T=60, metres=1.5):
    """The rest pose carried forward and sideways at standing height."""
    rot = quat.identity((T, len(skel.names)))
    root = np.zeros((T, 3))
    root[:, 1] = skel.rest_hips_height()
    root[:, 2] = np.linspace(0.0, metres, T)
    root[:, 0] = np.linspace(0.0, metres / 2, T)
    return rot, root


def test_a_leaning_body_dances_on_a_level_floor():
    skel = Skeleton.default()
    rig = leaning_rig()
    _, tilt_read, _ = rig_frame(rig, MAPPING, axes=np.zeros((0, 3)))   # no axes: the lean as read
    assert 1.0 < tilt_read < 2.0
    rot, root = walk(skel)
    res = retarget(skel, rot, root, rig, MAPPING)
    assert res.tilt == 0.0 and res.facing == 0.0
    P = world_positions(rig, res)
    feet = [rig.index(n) for n in ("LeftFoot", "RightFoot", "LeftToe", "RightToe")]
    low = P[:, feet, 1].min(axis=1) - rig_floor(rig, MAPPING)
    # 1.7 m of travel on a 1.4 degree tilt would put the soles 4 cm under the floor at the end
    np.testing.assert_allclose(low, 0.0, atol=1e-6)


def test_an_imported_rig_lying_on_its_back_is_read_exactly_lying():
    lying = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(-90.0))
    _, tilt, _ = rig_frame(leaning_rig(turn=lying), MAPPING)
    assert tilt == pytest.approx(90.0, abs=1e-9)


def test_a_rig_under_a_turned_parent_snaps_to_the_armature_axes():
    """30 degrees is too far from world up to snap there, but it is the armature's own up."""
    q = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(30.0))
    rig = leaning_rig(turn=q)
    _, tilt_world, _ = rig_frame(rig, MAPPING)
    assert abs(tilt_world - 30.0) > 1.0
    axes = np.concatenate([np.eye(3), quat.to_matrix(q).T])
    _, tilt, facing = rig_frame(rig, MAPPING, axes=axes)
    assert tilt == pytest.approx(30.0, abs=1e-6)


def test_a_body_leaning_past_the_snap_keeps_its_own_up():
    _, tilt, _ = rig_frame(leaning_rig(lean_m=0.6), MAPPING)
    assert tilt > 15.0


def test_clean_feet_pins_the_target_or_lets_it_glide_as_the_dance_does():
    """A body dragged 0.3 m over a foot in contact, the dance's own lock at pin 0.5 (its ball glides
    part of the way, as a waltz take's does), onto a rig of other proportions: without Clean Feet
    the target's ball glides another distance than the dance's (the transfer's own slide); with it
    the ball stays put, or with glide it moves as the dance's does, scaled to the rig."""
    from dance_synth_addon.core import footlock
    from dance_synth_addon.core.skeleton import fk
    skel = Skeleton.default()
    base = leaning_rig(lean_m=0.0)
    heads, tails = base.heads.copy(), base.tails.copy()
    for side in ("Left", "Right"):                      # knees 15 cm higher: a short thigh, a long shin
        heads[base.index(side + "Leg"), 1] += 0.15
        tails[base.index(side + "UpLeg"), 1] += 0.15
    rig = TargetRig(base.names, base.parents, heads, tails, base.rest)
    T = 60
    rot, root = walk(skel, T, metres=0.3)
    root[:, 0] = 0.0
    root[:, 1] -= 0.02                                  # knees a little bent: every pin reachable
    rot[:, skel.index["LeftUpLeg"]] = quat.from_axis_angle([1.0, 0.0, 0.0], np.radians(-20.0))
    rot[:, skel.index["LeftLeg"]] = quat.from_axis_angle([1.0, 0.0, 0.0], np.radians(30.0))   # a bent knee
    contacts = np.zeros((T, 2))
    contacts[5:55] = 1.0
    rot = footlock.lock_feet(skel, rot, root, contacts, pin=0.5)
    dance = np.ptp(fk(skel, rot, root)[0][10:50, skel.index["LeftToe"], 2])
    toe = rig.index("LeftToe")
    glide = {}
    for name, kw in (("raw", dict(clean_feet=False)), ("pinned", dict(clean_feet=True)),
                     ("glide", dict(clean_feet=True, glide=True))):
        res = retarget(skel, rot, root, rig, MAPPING, contacts=contacts, **kw)
        glide[name] = np.ptp(world_positions(rig, res)[10:50, toe, 2])
    want = res.scale * dance
    print(f"dance ball glides {100 * dance:.1f} cm (x{res.scale:.2f} = {100 * want:.1f}); target: "
          + ", ".join(f"{k} {100 * v:.1f} cm" for k, v in glide.items()))
    assert 0.07 < dance < 0.13                          # the lock left half of the body's 0.2 m
    assert abs(glide["raw"] - want) > 0.01              # the transfer slides the target on its own (1.3 cm)
    assert glide["pinned"] < 3e-3
    assert abs(glide["glide"] - want) < 3e-3
