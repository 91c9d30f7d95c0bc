"""UI, one file per Blender area it extends."""
from .view3d_sidebar import R2ET_PT_balance, R2ET_PT_mapping, R2ET_PT_retarget, R2ET_UL_mapping

CLASSES = [R2ET_PT_retarget, R2ET_UL_mapping, R2ET_PT_mapping, R2ET_PT_balance]
