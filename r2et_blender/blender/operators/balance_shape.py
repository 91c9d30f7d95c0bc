"""``r2et.balance_shape``: the balance button *Shape Only* (re-blends the cached R²ET intermediates)."""
from __future__ import annotations

import bpy

from .. import balance


class R2ET_OT_balance_shape(balance.TargetProp, bpy.types.Operator):
    """Every shape joint fixed at weight 1: the penetration-free pose (shape-aware module at full weight)"""

    bl_idname = "r2et.balance_shape"
    bl_label = "Shape Only"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return balance.run_operator(self, context, "shape")
