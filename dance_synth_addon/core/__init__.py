"""dance_synth core: stdlib + numpy only (no bpy, no torch), importable and tested anywhere."""
