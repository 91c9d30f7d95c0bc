"""Registration of every Blender class of the extension, and of the ``r2et`` CLI command."""
from __future__ import annotations

import bpy

_cli_handle = None


def _classes() -> list[type]:
    from . import properties, operators, ui

    return [*properties.CLASSES, *operators.CLASSES, *ui.CLASSES]


def register() -> None:
    global _cli_handle
    from . import properties
    from .cli_command import execute

    for cls in _classes():
        bpy.utils.register_class(cls)
    properties.attach()
    _cli_handle = bpy.utils.register_cli_command("r2et", execute)


def unregister() -> None:
    global _cli_handle
    from . import properties

    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    properties.detach()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
