"""The target's skin weights as the scene reader gathers them (from a bmesh deform layer): the
same (V, B) matrix as reading each vertex's ``MeshVertex.groups``, groups that name no bone
ignored, vertices without groups all zero."""
from __future__ import annotations

import numpy as np

import rigs


def _reference(mesh_obj, bone_names) -> np.ndarray:
    """Vertex by vertex through ``MeshVertex.groups`` (the slow, obvious way)."""
    names = {g.index: g.name for g in mesh_obj.vertex_groups}
    col = {n: i for i, n in enumerate(bone_names)}
    out = np.zeros((len(mesh_obj.data.vertices), len(bone_names)), dtype=np.float32)
    for v in mesh_obj.data.vertices:
        for g in v.groups:
            name = names.get(g.group)
            if name in col:
                out[v.index, col[name]] += g.weight
    return out


def test_skin_weights_match_the_vertex_groups(empty_scene):
    from r2et_blender.blender import scene_reader

    arm, mesh = rigs.build_character("mixamo", "T", resolution=0.6)
    rig = scene_reader.read_rig(arm)
    n = len(mesh.data.vertices)
    extra = mesh.vertex_groups.new(name="NotABone")  # ignored
    extra.add(list(range(0, n, 7)), 0.25, "REPLACE")
    hips = mesh.vertex_groups["Hips"]
    hips.add([1, 2, 3], 0.5, "ADD")
    bare = [5, 6]
    for g in mesh.vertex_groups:
        g.remove(bare)
    got = scene_reader._skin_weights(mesh, rig.bone_names)
    want = _reference(mesh, rig.bone_names)
    assert got.dtype == np.float32 and got.shape == (n, len(rig.bone_names))
    assert np.array_equal(got, want)
    assert not got[bare].any() and got.sum() > 0.5 * n
    # A mesh without any vertex-group weights: all zero.
    for g in list(mesh.vertex_groups):
        mesh.vertex_groups.remove(g)
    assert not scene_reader._skin_weights(mesh, rig.bone_names).any()
