"""dance_synth: TC-LSTM dance synthesis for Blender (Zhuang et al., "Towards 3D Dance Motion
Synthesis and Control"). bpy modules are imported inside register() so that
`python -m dance_synth_addon.core` works without Blender."""

_cli_handle = None
_classes = ()


def register():
    global _cli_handle, _classes
    import bpy
    from . import props, ops, ui, cli
    _classes = props.classes + ops.classes + ui.classes
    for c in _classes:
        bpy.utils.register_class(c)
    props.register()
    if hasattr(bpy.utils, "register_cli_command"):
        _cli_handle = bpy.utils.register_cli_command("dance_synth", cli.handler)


def unregister():
    global _cli_handle, _classes
    import bpy
    from . import props
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    props.unregister()
    for c in reversed(_classes):
        bpy.utils.unregister_class(c)
    _classes = ()
