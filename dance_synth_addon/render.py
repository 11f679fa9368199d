"""Render setup for headless clips: a floor, a sun, and a camera that follows the dancer along
a smoothed root path; MP4 (H.264 + AAC with the song from the sequencer) or PNG frames."""
import os

import bpy
import numpy as np

from . import bake
from .core.melody import gaussian_smooth


def setup_stage(context, arm_obj, resolution=(1280, 720), engine="BLENDER_WORKBENCH", follow_bone=None):
    """Floor, sun, camera following arm_obj's follow_bone (default: its first bone) over the range."""
    scene = context.scene
    r = scene.render
    r.engine = engine
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    if engine == "BLENDER_WORKBENCH":
        scene.display.shading.light = "STUDIO"
        scene.display.shading.color_type = "OBJECT"
        scene.display.shading.show_shadows = True
        scene.display.shading.show_cavity = True
        # FXAA, not 8 samples: measured on llvmpipe at 640x360, 0.21 against 0.51 s a frame
        scene.display.render_aa = "FXAA"
    elif engine == "CYCLES":
        scene.cycles.device = "CPU"
        scene.cycles.samples = 16
        scene.cycles.use_denoising = False
    # floor
    me = bpy.data.meshes.new("DanceFloor")
    s = 12.0
    me.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("DanceFloor", me)
    floor.color = (0.55, 0.58, 0.62, 1.0)
    scene.collection.objects.link(floor)
    if engine != "BLENDER_WORKBENCH":
        mat = bpy.data.materials.new("DanceFloor")
        mat.diffuse_color = floor.color
        me.materials.append(mat)
    sun_data = bpy.data.lights.new("DanceSun", "SUN")
    sun_data.energy = 3.0
    sun = bpy.data.objects.new("DanceSun", sun_data)
    sun.rotation_euler = (0.7, 0.2, 0.6)
    scene.collection.objects.link(sun)
    # camera target follows the smoothed hips path
    target = bpy.data.objects.new("DanceCamTarget", None)
    scene.collection.objects.link(target)
    _key_follow_path(context, arm_obj, target, follow_bone)
    cam_data = bpy.data.cameras.new("DanceCam")
    cam_data.lens = 35
    cam = bpy.data.objects.new("DanceCam", cam_data)
    scene.collection.objects.link(cam)
    cam.parent = target
    cam.location = (0.0, -5.0, 0.15)
    cam.rotation_euler = (np.radians(88), 0.0, 0.0)
    scene.camera = cam
    if scene.world is None:
        scene.world = bpy.data.worlds.new("DanceWorld")
    scene.world.color = (0.08, 0.09, 0.11)
    return cam


def _key_follow_path(context, arm_obj, target, follow_bone=None):
    """Keys on the camera target: the hips' x/y path (world), smoothed over ~1 s, at 1 m height."""
    scene = context.scene
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    hips = arm_obj.pose.bones[follow_bone] if follow_bone else arm_obj.pose.bones[0]
    pts = []
    for f in frames:
        scene.frame_set(int(f))
        pts.append(np.array(arm_obj.matrix_world @ hips.head))
    pts = np.array(pts)
    sm = gaussian_smooth(pts, 0.8 * bake.scene_fps(scene))
    action, slot, cbag = bake.new_action(target, "DanceCamFollow")
    for k in range(2):
        bake.write_fcurve(cbag, "location", k, frames.astype(np.float32), sm[:, k], "Follow")
    bake.write_fcurve(cbag, "location", 2, frames.astype(np.float32), np.full(len(frames), 0.9), "Follow")
    target.animation_data_create()
    target.animation_data.action = action
    target.animation_data.action_slot = slot
    scene.frame_set(scene.frame_start)


def render(context, out_path, video=True):
    """Render the frame range: `out_path` is an .mp4 (video) or a folder/prefix for PNG frames."""
    scene = context.scene
    r = scene.render
    if video:
        r.image_settings.media_type = "VIDEO"
        r.image_settings.file_format = "FFMPEG"
        r.ffmpeg.format = "MPEG4"
        r.ffmpeg.codec = "H264"
        r.ffmpeg.constant_rate_factor = "MEDIUM"
        r.ffmpeg.audio_codec = "AAC"
        r.use_file_extension = False
    else:
        r.image_settings.media_type = "IMAGE"
        r.image_settings.file_format = "PNG"
        r.filepath = out_path
        bpy.ops.render.render(animation=True)
        return
    # a video is rendered beside its target and renamed into place: a failed render keeps the old file
    folder, name = os.path.split(os.path.abspath(out_path))
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.tmp{os.path.splitext(name)[1]}")
    r.filepath = tmp
    try:
        bpy.ops.render.render(animation=True)
        os.replace(tmp, out_path)
    finally:
        r.filepath = out_path
        if os.path.exists(tmp):
            os.unlink(tmp)
