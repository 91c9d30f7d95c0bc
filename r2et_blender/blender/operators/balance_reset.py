"""``r2et.balance_reset``: the balance button *Reset to Learned* (re-blends the cached R²ET intermediates)."""
from __future__ import annotations

import bpy

from .. import balance


class R2ET_OT_balance_reset(balance.TargetProp, bpy.types.Operator):
    """Every shape joint back to the learned gate (gain 1) and the strength the result was made with"""

    bl_idname = "r2et.balance_reset"
    bl_label = "Reset to Learned"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return balance.run_operator(self, context, "learned")
