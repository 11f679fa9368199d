"""Build dist/dance_synth-<version>.zip (the extension, with the bundled weights) with the
blender_ext.py that ships inside the bpy wheel, validate it, and print its size.

    python build_addon.py
"""
import os
import subprocess
import sys
import tomllib

ROOT = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(ROOT, "dance_synth_addon")
DIST = os.path.join(ROOT, "dist")


def blender_ext():
    import importlib.util
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        raise SystemExit("bpy (the wheel, pip install bpy==5.0.1) is needed for its blender_ext.py")
    base = os.path.dirname(spec.origin)
    path = os.path.join(base, "5.0", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
    if not os.path.exists(path):
        raise SystemExit(f"blender_ext.py not found at {path}")
    return path


def build():
    with open(os.path.join(SRC, "blender_manifest.toml"), "rb") as f:
        version = tomllib.load(f)["version"]
    if not os.path.exists(os.path.join(SRC, "weights", "tclstm.npz")):
        raise SystemExit("dance_synth_addon/weights/tclstm.npz is missing: export the trained model first")
    os.makedirs(DIST, exist_ok=True)
    out = os.path.join(DIST, f"dance_synth-{version}.zip")
    if os.path.exists(out):
        os.remove(out)
    ext = blender_ext()
    subprocess.run([sys.executable, ext, "build", "--source-dir", SRC, "--output-dir", DIST], check=True)
    subprocess.run([sys.executable, ext, "validate", out], check=True)
    print(f"built {os.path.relpath(out, ROOT)}: {os.path.getsize(out) / 2**20:.1f} MB")
    return out


if __name__ == "__main__":
    build()
