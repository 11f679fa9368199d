"""Run the in-Blender tests inside the bpy module and exit with pytest's code:

    python blender_tests/run.py [pytest args]
"""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

if __name__ == "__main__":
    import tempfile
    # a private user config, so installing the extension in a test never touches the real one
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="dance_synth_blender_user_"))
    import bpy  # noqa: F401  (imported first: the tests run against this Blender)
    import pytest
    sys.exit(pytest.main([HERE, "-p", "no:cacheprovider"] + sys.argv[1:]))
