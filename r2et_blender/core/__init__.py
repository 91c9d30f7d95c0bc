"""bpy-free core of r2et-blender: skeleton, rotations, mapping, data types, methods.

Nothing under this package imports ``bpy``.
"""
