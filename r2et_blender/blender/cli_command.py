"""``blender -c r2et ARGS``: the same command line inside a real Blender."""
from __future__ import annotations


def execute(args: list[str]) -> int:
    """Entry point given to ``bpy.utils.register_cli_command``; returns the exit code."""
    from ..cli import main

    try:
        return main(list(args))
    except SystemExit as exc:  # argparse exits on --help and on usage errors
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
