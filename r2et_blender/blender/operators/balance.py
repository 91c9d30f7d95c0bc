"""``r2et.balance``: the balance buttons (Semantics Only, Shape Only, Reset to Learned) and
Re-blend, one operator whose ``preset`` says which (all re-blend the cached R²ET intermediates)."""
from __future__ import annotations

import bpy

from .. import balance

_ITEMS = {
    "semantics": ("Semantics Only", "Every shape joint fixed at weight 0: the semantics-preserving pose "
                  "(skeleton-aware module only)"),
    "shape": ("Shape Only", "Every shape joint fixed at weight 1: the shape-aware pose that keeps limbs out of "
              "the body"),
    "learned": ("Reset to Learned", "Every shape joint learned with gain 1 and the run's strength: the network's "
                "own balance"),
    "current": ("Re-blend", "Re-blend the target's R²ET result with the current balance settings and their keys "
                "(after editing the keys of animated settings)"),
}


class R2ET_OT_balance(balance.TargetProp, bpy.types.Operator):
    """Re-blend the target's R²ET result with a balance button's settings or the current ones"""

    bl_idname = "r2et.balance"
    bl_label = "Balance"
    bl_options = {"REGISTER", "UNDO"}

    preset: bpy.props.EnumProperty(
        name="Preset", items=[(k, label, tip) for k, (label, tip) in _ITEMS.items()], default="current",
        options={"SKIP_SAVE"}, description="Which settings to re-blend with")

    @classmethod
    def description(cls, _context, properties):
        return _ITEMS[properties.preset][1]

    def execute(self, context):
        return balance.run_operator(self, context, None if self.preset == "current" else self.preset)
