"""UI, one file per Blender area it extends."""
from .view3d_sidebar import R2ET_PT_retarget

CLASSES = [R2ET_PT_retarget]
