"""``r2et.balance_semantics``: the balance button *Semantics Only* (re-blends the cached R²ET intermediates)."""
from __future__ import annotations

import bpy

from .. import balance


class R2ET_OT_balance_semantics(balance.TargetProp, bpy.types.Operator):
    """Every shape joint fixed at weight 0: the semantics-preserving pose (skeleton-aware module only)"""

    bl_idname = "r2et.balance_semantics"
    bl_label = "Semantics Only"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return balance.run_operator(self, context, "semantics")
