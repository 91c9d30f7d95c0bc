"""Operators, one per file."""
from .retarget import R2ET_OT_retarget

CLASSES = [R2ET_OT_retarget]
