"""Errors raised by the core and the Blender layer. Each carries one clear, user-facing line."""
from __future__ import annotations


class R2ETError(Exception):
    """Base class: the message is shown to the user as it is."""


class MappingError(R2ETError):
    """A rig cannot be mapped onto the 22 canonical joints."""


class RigError(R2ETError):
    """A rig or character is unusable (degenerate rest pose, no mesh weights, ...)."""


class MotionError(R2ETError):
    """A motion is unusable (no action, no frames, too long, ...)."""


class FileFormatError(R2ETError):
    """A file cannot be read or written in the requested format."""
