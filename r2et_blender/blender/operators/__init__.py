"""Operators, one per file."""
from .balance_apply import R2ET_OT_balance_apply
from .balance_reset import R2ET_OT_balance_reset
from .balance_semantics import R2ET_OT_balance_semantics
from .balance_shape import R2ET_OT_balance_shape
from .mapping_detect import R2ET_OT_mapping_detect
from .mapping_load import R2ET_OT_mapping_load
from .mapping_save import R2ET_OT_mapping_save
from .retarget import R2ET_OT_retarget
from .retarget_batch import R2ET_OT_retarget_batch

CLASSES = [R2ET_OT_retarget, R2ET_OT_retarget_batch, R2ET_OT_mapping_detect, R2ET_OT_mapping_save, R2ET_OT_mapping_load,
           R2ET_OT_balance_semantics, R2ET_OT_balance_shape, R2ET_OT_balance_reset, R2ET_OT_balance_apply]
