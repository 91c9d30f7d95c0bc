"""Thin Blender layer: scene reading, key writing, operators, panel, properties, command line.

Everything that imports ``bpy`` lives here; the retargeting maths stays in :mod:`..core`.
"""
