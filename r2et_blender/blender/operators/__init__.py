"""Operators, one per file."""
from .balance import R2ET_OT_balance
from .mapping_detect import R2ET_OT_mapping_detect
from .mapping_load import R2ET_OT_mapping_load
from .mapping_save import R2ET_OT_mapping_save
from .retarget import R2ET_OT_retarget
from .retarget_batch import R2ET_OT_retarget_batch

CLASSES = [R2ET_OT_retarget, R2ET_OT_retarget_batch, R2ET_OT_mapping_detect, R2ET_OT_mapping_save, R2ET_OT_mapping_load,
           R2ET_OT_balance]
