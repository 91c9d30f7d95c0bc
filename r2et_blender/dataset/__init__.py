"""Training and validation data: Bandai Namco motion read through the scene reader, and
per-character tensors. Needs the bpy module (the data path is the same as the add-on's)."""
