"""Build the bundled characters (``assets/characters/NAME.glb``) from their cards.

Usage (needs ``bpy`` and the ``assets`` extras: ``anny`` next to ``torch==2.13.0``)::

    python -m r2et_blender.assets.build_characters [--only NAME ...] [--cards DIR] [--out DIR]
    python -m r2et_blender.assets.build_characters --readme-only    # README.md from the cards

For each card (:mod:`.cards`) the builder

1. evaluates anny (float64, CPU; rig ``mixamo``, topology ``anny-notongue``) with the card's
   phenotype knobs and local changes and takes the rest mesh, bone heads, tails and rolls and the
   skin weights (anny's native rest is an A-pose: arms about 45 degrees down);
2. keeps the 4 largest weights of each vertex (renormalised: glTF carries 4 influences);
3. for ``"rest": "T"`` swings the arms straight and horizontal, palms down (upper arm, forearm and
   hand; fingers follow the hand; the clavicles stay), posing the mesh by linear blend skinning with
   those weights;
4. moves the body so that its lowest vertex is on the floor and the hips are above the origin
   (Blender frame: Z-up, front -Y, left +X, metres);
5. in an empty Blender scene makes the armature (Mixamo bone names without prefix; bone heads at
   anny's joints, tails towards the child joint or, for leaves, at anny's end points, anny's rolls)
   and the skinned mesh (vertex groups, Armature modifier), and writes a ``.glb`` with Blender's
   glTF exporter (no animation, no UVs, no materials; full anny resolution);
6. imports the file back through the project's scene reader and writes the measurements into the
   card (``measured``), and rewrites the folder's ``README.md`` from all its cards.

anny caches its model data (about 1.1 GB, a minute to build the first time) under
``$ANNY_CACHE_DIR`` or ``~/.cache/anny`` (``--anny-cache`` overrides); nothing is downloaded.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import quaternion as Q
from . import cards as cards_mod

ANNY_RIG = "mixamo"
ANNY_TOPOLOGY = "anny-notongue"
"""anny's own triangulated body with eyes, without the tongue (an inner part that only gets in
the way of inside/outside tests)."""
ANNY_LOCAL_CHANGES = "default"
"""Which local-change blend shapes the model loads (all but the nipple ones); a card may use any
of them."""
BONE_PREFIX = "mixamorig:"
MAX_INFLUENCES = 4
TORCH_THREADS = 2

_FORWARD = np.array([0.0, -1.0, 0.0])
"""The character's front in Blender's frame."""


@dataclass
class Body:
    """A character's rest geometry in Blender's frame (Z-up, front -Y, left +X, metres)."""

    vertices: np.ndarray
    """(V, 3) float64"""
    faces: np.ndarray
    """(F, 3) int64 triangles"""
    bone_names: list[str]
    """Mixamo names without prefix, parents before children."""
    parents: np.ndarray
    """(B,) parent index, -1 for the root."""
    heads: np.ndarray
    """(B, 3)"""
    tails: np.ndarray
    """(B, 3)"""
    rolls: np.ndarray
    """(B,) Blender bone roll (radians) of the rest (A-pose) bones."""
    weight_bones: np.ndarray
    """(V, 4) int64 bone index of each influence."""
    weight_values: np.ndarray
    """(V, 4) float64 influence weights (rows sum to 1; unused slots are 0)."""
    rotations: np.ndarray | None = None
    """(B, 4) world rotation applied to each bone since the A-pose rest (None: unposed)."""


# --- anny -----------------------------------------------------------------------------------------

def load_model(*, threads: int = TORCH_THREADS, cache_dir: str | Path | None = None):
    """anny's full-body model with the Mixamo rig (float64, CPU, torch linear blend skinning)."""
    import torch

    torch.set_num_threads(max(1, int(threads)))
    import anny
    import anny.paths

    if cache_dir is not None:
        anny.paths.set_anny_cache_path(Path(cache_dir))
    return anny.Anny(rig=ANNY_RIG, topology=ANNY_TOPOLOGY, local_changes=ANNY_LOCAL_CHANGES,
                     skinning_method="lbs")


def anny_version() -> str:
    import importlib.metadata

    return importlib.metadata.version("anny")


def cap_influences(indices: np.ndarray, weights: np.ndarray, limit: int = MAX_INFLUENCES
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The ``limit`` largest influences of each vertex, renormalised (ties: lower bone first)."""
    indices = np.asarray(indices, dtype=np.int64)
    weights = np.asarray(weights, dtype=np.float64)
    # Sort by weight descending, then bone index ascending (lexsort: last key is primary).
    order = np.lexsort((indices, -weights), axis=1)[:, :limit]
    top_i = np.take_along_axis(indices, order, axis=1)
    top_w = np.take_along_axis(weights, order, axis=1)
    top_w[top_w <= 0.0] = 0.0
    top_i[top_w == 0.0] = 0
    total = top_w.sum(axis=1, keepdims=True)
    if (total <= 0).any():
        raise ValueError(f"{int((total <= 0).sum())} vertices have no skin weight")
    return top_i, top_w / total


def body_from_card(model, card: dict) -> Body:
    """Evaluate anny for a card: its rest (A-pose) body."""
    import torch

    labels = set(model.local_change_labels)
    unknown = sorted(set(card["local_changes"]) - labels)
    if unknown:
        raise cards_mod.CardError(f"{card['name']}: unknown anny local change(s) {', '.join(unknown)}")
    if list(model.phenotype_labels) != list(cards_mod.PHENOTYPE_KNOBS):
        raise RuntimeError(f"anny's phenotype knobs are {model.phenotype_labels}, expected {cards_mod.PHENOTYPE_KNOBS}")
    phenotype = {k: float(card["phenotype"][k]) for k in cards_mod.PHENOTYPE_KNOBS}
    changes = {k: float(v) for k, v in sorted(card["local_changes"].items())}
    with torch.no_grad():
        out = model(phenotype_kwargs=phenotype, local_changes_kwargs=changes or None)
        vertices = out["rest_vertices"][0].cpu().numpy().astype(np.float64)
        heads = out["rest_bone_heads"][0].cpu().numpy().astype(np.float64)
        tails = out["rest_bone_tails"][0].cpu().numpy().astype(np.float64)
        roll_mats = model.bone_rolls_rotmat[0].cpu().numpy()
        faces = model.faces.cpu().numpy().astype(np.int64)
        w_idx = model.vertex_bone_indices.cpu().numpy()
        w_val = model.vertex_bone_weights.cpu().numpy()
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise RuntimeError("anny's topology is expected to be triangulated")
    names = [str(n) for n in model.bone_labels]
    if not all(n.startswith(BONE_PREFIX) for n in names):
        raise RuntimeError(f"anny's {ANNY_RIG} rig has unexpected bone names: {names[:3]} ...")
    parents = np.asarray(model.bone_parents, dtype=np.int64)
    if any(p >= b for b, p in enumerate(parents)):
        raise RuntimeError("anny's bones are expected parents first")
    # Roll matrices are rotations about the bone's Y axis: [[c, 0, s], [0, 1, 0], [-s, 0, c]].
    rolls = np.arctan2(roll_mats[:, 0, 2], roll_mats[:, 0, 0])
    top_i, top_w = cap_influences(w_idx, w_val)
    return Body(vertices=vertices, faces=faces, bone_names=[n[len(BONE_PREFIX):] for n in names],
                parents=parents, heads=heads, tails=tails, rolls=rolls,
                weight_bones=top_i, weight_values=top_w)


# --- poses ----------------------------------------------------------------------------------------

def tpose_rotations(body: Body) -> np.ndarray:
    """(B, 4) world rotations taking anny's A-pose to the T-pose: each upper arm, forearm and hand
    swung onto the horizontal sideways line (minimal swings; the hand also turned palm down, its
    index knuckle forward); fingers follow the hand, every other bone stays."""
    index = {n: i for i, n in enumerate(body.bone_names)}
    h = body.heads
    own: dict[int, np.ndarray] = {}
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        out = np.array([sign, 0.0, 0.0])
        arm, fore, hand = (index[side + n] for n in ("Arm", "ForeArm", "Hand"))
        middle, first, pinky = (index[f"{side}Hand{n}1"] for n in ("Middle", "Index", "Pinky"))
        g_arm = Q.between_vectors(h[fore] - h[arm], out)
        g_fore = Q.multiply(Q.between_vectors(Q.rotate(g_arm, h[hand] - h[fore]), out), g_arm)
        along = Q.rotate(g_fore, h[middle] - h[hand])
        across = Q.rotate(g_fore, h[first] - h[pinky])
        g_hand = Q.multiply(Q.align_frames(along, across, out, _FORWARD), g_fore)
        own.update({arm: g_arm, fore: g_fore, hand: g_hand})
    g = Q.identity((len(body.bone_names),))
    for b, p in enumerate(body.parents):
        g[b] = own[b] if b in own else (g[p] if p >= 0 else g[b])
    return Q.normalize(g)


def posed(body: Body, rotations: np.ndarray) -> Body:
    """The body with its bones rotated by ``rotations`` (world, about each bone's head, chained
    down the hierarchy) and its mesh deformed by linear blend skinning."""
    n = len(body.bone_names)
    heads = np.empty_like(body.heads)
    for b in range(n):
        p = body.parents[b]
        heads[b] = body.heads[b] if p < 0 else heads[p] + Q.rotate(rotations[p], body.heads[b] - body.heads[p])
    tails = heads + Q.rotate(rotations, body.tails - body.heads)
    mats = Q.to_matrix(rotations)  # (B, 3, 3)
    verts = np.zeros_like(body.vertices)
    for k in range(body.weight_bones.shape[1]):
        b = body.weight_bones[:, k]
        w = body.weight_values[:, k:k + 1]
        local = body.vertices - body.heads[b]
        verts += w * (np.einsum("vij,vj->vi", mats[b], local) + heads[b])
    return Body(vertices=verts, faces=body.faces, bone_names=body.bone_names, parents=body.parents,
                heads=heads, tails=tails, rolls=body.rolls, weight_bones=body.weight_bones,
                weight_values=body.weight_values, rotations=rotations)


def placed(body: Body) -> Body:
    """The body moved so that its lowest vertex touches the floor (z = 0) and the hips are
    above the origin."""
    hips = body.heads[0]
    shift = np.array([-hips[0], -hips[1], -body.vertices[:, 2].min()])
    return Body(vertices=body.vertices + shift, faces=body.faces, bone_names=body.bone_names,
                parents=body.parents, heads=body.heads + shift, tails=body.tails + shift,
                rolls=body.rolls, weight_bones=body.weight_bones, weight_values=body.weight_values,
                rotations=body.rotations)


def make_body(model, card: dict) -> Body:
    body = body_from_card(model, card)
    if card["rest"] == "T":
        body = posed(body, tpose_rotations(body))
    return placed(body)


# --- Blender --------------------------------------------------------------------------------------

def build_scene(body: Body, name: str):
    """Armature + skinned mesh in the current (empty) scene; returns (armature, mesh) objects."""
    import bpy
    from mathutils import Matrix

    scene = bpy.context.scene
    arm_data = bpy.data.armatures.new(name)
    arm_obj = bpy.data.objects.new(name, arm_data)
    scene.collection.objects.link(arm_obj)
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    bpy.context.view_layer.objects.active = arm_obj
    arm_obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    edit = arm_data.edit_bones
    bones = []
    for b, bone_name in enumerate(body.bone_names):
        eb = edit.new(bone_name)
        bones.append(eb)
        p = body.parents[b]
        if p >= 0:
            eb.parent = bones[p]
        eb.use_connect = False
    if body.rotations is None:
        for b, eb in enumerate(bones):
            eb.head, eb.tail, eb.roll = body.heads[b], body.tails[b], float(body.rolls[b])
    else:
        # The A-pose bones give each bone's rest orientation (head, tail, roll as anny defines
        # them); the posed bone is that orientation turned by its rotation, at its posed head.
        mats = Q.to_matrix(body.rotations)
        lengths = np.linalg.norm(body.tails - body.heads, axis=1)
        for b, eb in enumerate(bones):
            direction = Q.rotate(Q.inverse(body.rotations[b]), body.tails[b] - body.heads[b])
            eb.head = (0.0, 0.0, 0.0)
            eb.tail = tuple(direction)
            eb.roll = float(body.rolls[b])
        for b, eb in enumerate(bones):
            m = np.array(eb.matrix, dtype=np.float64)
            m[:3, :3] = mats[b] @ m[:3, :3]
            m[:3, 3] = body.heads[b]
            eb.matrix = Matrix(m.tolist())
            eb.length = float(lengths[b])
    bpy.ops.object.mode_set(mode="OBJECT")

    me = bpy.data.meshes.new(f"{name}_body")
    me.from_pydata(body.vertices.tolist(), [], body.faces.tolist())
    me.shade_smooth()
    me.update()
    mesh_obj = bpy.data.objects.new(f"{name}_body", me)
    scene.collection.objects.link(mesh_obj)
    mesh_obj.parent = arm_obj
    groups = [mesh_obj.vertex_groups.new(name=n) for n in body.bone_names]
    for v in range(len(body.vertices)):
        for b, w in zip(body.weight_bones[v], body.weight_values[v]):
            if w > 0.0:
                groups[b].add([v], float(w), "REPLACE")
    mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    bpy.context.view_layer.update()
    return arm_obj, mesh_obj


def export_glb(path: Path, licence: str) -> None:
    import bpy

    result = bpy.ops.export_scene.gltf(
        filepath=str(path), export_format="GLB", use_selection=False, export_yup=True,
        export_apply=False, export_texcoords=False, export_normals=True, export_tangents=False,
        export_materials="NONE", export_vertex_color="NONE", export_attributes=False,
        export_cameras=False, export_lights=False, export_extras=False, export_animations=False,
        export_skins=True, export_influence_nb=MAX_INFLUENCES, export_all_influences=False,
        export_morph=False, export_def_bones=False, export_leaf_bone=False,
        export_rest_position_armature=True, export_copyright=licence, will_save_settings=False,
    )
    if "FINISHED" not in result:
        raise RuntimeError(f"{path.name}: the glTF export failed ({result})")


def measure_glb(path: Path) -> dict:
    """Read a built file back through the project's scene reader; the card's ``measured`` block."""
    import bpy

    from ..blender import file_io, scene_reader

    bpy.ops.wm.read_homefile(use_empty=True)
    objects = file_io.import_file(path)
    arm = file_io.pick_armature(objects, role="target", path=path)
    character = scene_reader.read_character(arm, require_mesh=True)
    if character.rig.preset != "mixamo" or not character.present.all() or character.rig.reference != "rest":
        raise RuntimeError(f"{path.name}: read back as preset {character.rig.preset!r}, reference "
                           f"{character.rig.reference!r}, {int(character.present.sum())} of 22 joints")
    measured = cards_mod.body_measurements(character.vertices, character.weights)
    measured.update(vertices=int(len(character.vertices)), faces=int(len(character.faces)),
                    bones=int(len(arm.data.bones)))
    return measured


def build_character(model, card: dict, out_dir: Path, *, version: str | None = None) -> dict:
    """Build one character into ``out_dir`` (NAME.glb and its updated card); returns the card."""
    import bpy

    version = version or anny_version()
    licence = cards_mod.LICENCE.format(version=version)
    body = make_body(model, card)
    bpy.ops.wm.read_homefile(use_empty=True)
    build_scene(body, card["name"])
    out_dir.mkdir(parents=True, exist_ok=True)
    glb = out_dir / f"{card['name']}.glb"
    export_glb(glb, licence)
    card = {k: card[k] for k in cards_mod.INPUT_FIELDS}
    card["measured"] = measure_glb(glb)
    card["anny"] = {"version": version, "rig": ANNY_RIG, "topology": ANNY_TOPOLOGY,
                    "local_changes": ANNY_LOCAL_CHANGES}
    card["file"] = glb.name
    card["licence"] = licence
    cards_mod.card_path(card["name"], out_dir).write_text(cards_mod.card_text(card), encoding="utf-8")
    bpy.ops.wm.read_homefile(use_empty=True)
    return card


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m r2et_blender.assets.build_characters",
                                     description="Build the bundled characters from their cards with anny.")
    parser.add_argument("--only", action="append", metavar="NAME", help="build only this character (repeatable)")
    parser.add_argument("--cards", type=Path, default=cards_mod.CHARACTERS_DIR, help="folder of the cards")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: the cards' folder)")
    parser.add_argument("--anny-cache", type=Path, default=None,
                        help="anny's cache folder (default: $ANNY_CACHE_DIR or ~/.cache/anny)")
    parser.add_argument("--threads", type=int, default=TORCH_THREADS, help="torch threads")
    parser.add_argument("--readme-only", action="store_true",
                        help="only rewrite README.md from the cards (needs neither anny nor bpy)")
    args = parser.parse_args(argv)
    out_dir = args.out or args.cards
    try:
        cards = cards_mod.load_cards(args.cards)
    except cards_mod.CardError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.readme_only:
        (args.cards / "README.md").write_text(cards_mod.readme_text(cards), encoding="utf-8")
        print(f"wrote {args.cards / 'README.md'}")
        return 0
    if args.only:
        unknown = sorted(set(args.only) - {c["name"] for c in cards})
        if unknown:
            print(f"error: no card for {', '.join(unknown)} in {args.cards}", file=sys.stderr)
            return 2
        cards = [c for c in cards if c["name"] in args.only]
    if not cards:
        print(f"error: no cards in {args.cards}", file=sys.stderr)
        return 2
    try:
        import anny  # noqa: F401
    except ImportError as exc:
        print(f"error: anny is not installed ({exc}); pip install -e '.[assets]'", file=sys.stderr)
        return 2
    start = time.perf_counter()
    model = load_model(threads=args.threads, cache_dir=args.anny_cache)
    print(f"anny {anny_version()} model ready in {time.perf_counter() - start:.1f} s", flush=True)
    version = anny_version()
    for i, card in enumerate(cards, 1):
        t0 = time.perf_counter()
        built = build_character(model, card, out_dir, version=version)
        m = built["measured"]
        size = (out_dir / built["file"]).stat().st_size
        print(f"[{i}/{len(cards)}] {built['name']:<16} {built['split']:<5} {built['rest']}-pose "
              f"height {m['height_m']:.3f} m  torso/height {m['torso_width_ratio']:.3f}  "
              f"{m['vertices']} vertices  {size / 1e6:.2f} MB  ({time.perf_counter() - t0:.1f} s)", flush=True)
    if out_dir.resolve() != args.cards.resolve():
        for card in cards_mod.load_cards(args.cards):
            target = cards_mod.card_path(card["name"], out_dir)
            if not target.exists():
                shutil.copyfile(cards_mod.card_path(card["name"], args.cards), target)
    readme = out_dir / "README.md"
    readme.write_text(cards_mod.readme_text(cards_mod.load_cards(out_dir)), encoding="utf-8")
    total = sum(p.stat().st_size for p in out_dir.glob("*.glb"))
    print(f"done in {time.perf_counter() - start:.1f} s; {len(list(out_dir.glob('*.glb')))} files, "
          f"{total / 1e6:.1f} MB in {out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
