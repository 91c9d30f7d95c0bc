"""``r2et.balance_apply``: re-blend the target's R²ET result with its balance settings (after
editing the keys of animated settings, which triggers no update by itself)."""
from __future__ import annotations

import bpy

from .. import balance


class R2ET_OT_balance_apply(balance.TargetProp, bpy.types.Operator):
    """Re-blend the target's R²ET result with the current balance settings and their keys"""

    bl_idname = "r2et.balance_apply"
    bl_label = "Re-blend"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return balance.run_operator(self, context, None)
