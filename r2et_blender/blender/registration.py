"""Registration of every Blender class of the extension, and of the ``r2et`` CLI command."""
from __future__ import annotations

import bpy

_cli_handle = None


def _classes() -> list[type]:
    from . import operators, preferences, properties, ui

    # Property groups before what points at them; a parent panel before its sub-panels.
    return [*properties.CLASSES, *preferences.CLASSES, *operators.CLASSES, *ui.CLASSES]


def _apply_preferences() -> None:
    """Apply the saved add-on preferences (backend, model file) once Blender has loaded them."""
    from . import preferences

    try:
        preferences.apply()
    except Exception as exc:  # reported again by r2et.retarget; never break start-up
        print(f"R²ET preferences: {exc}")
    return None


def _use_extension_cache() -> None:
    """Per-character preparation (:mod:`..core.prep_cache`) goes to the extension's user folder
    when installed as an extension; a dev package keeps the default (``XDG_CACHE_HOME``)."""
    from ..core import prep_cache
    from .preferences import ADDON_ID

    try:
        prep_cache.set_directory(bpy.utils.extension_path_user(ADDON_ID, path="cache", create=True))
    except (ValueError, KeyError):  # not running as an extension
        prep_cache.set_directory(None)


def register() -> None:
    global _cli_handle
    from . import properties
    from .cli_command import execute

    _use_extension_cache()
    for cls in _classes():
        bpy.utils.register_class(cls)
    properties.attach()
    _cli_handle = bpy.utils.register_cli_command("r2et", execute)
    if not bpy.app.timers.is_registered(_apply_preferences):
        bpy.app.timers.register(_apply_preferences, first_interval=0.0, persistent=False)
    if _flush_handles not in bpy.app.handlers.save_pre:
        bpy.app.handlers.save_pre.append(_flush_handles)


@bpy.app.handlers.persistent  # kept across file loads (handlers are cleared on load otherwise)
def _flush_handles(*args) -> None:
    """``save_pre``: the handles a slider move left for later are written before the file is."""
    from . import balance_keys

    balance_keys.flush_handles()


def unregister() -> None:
    global _cli_handle
    from . import properties

    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    if bpy.app.timers.is_registered(_apply_preferences):
        bpy.app.timers.unregister(_apply_preferences)
    from . import balance_keys

    if _flush_handles in bpy.app.handlers.save_pre:
        bpy.app.handlers.save_pre.remove(_flush_handles)
    if bpy.app.timers.is_registered(balance_keys.flush_handles):
        bpy.app.timers.unregister(balance_keys.flush_handles)
    balance_keys.flush_handles()
    properties.detach()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
