"""The whole user path in a stock Blender: run by scripts/stock_test.sh with the Python of a
virtual environment that holds only the bpy wheel (and what it pulls in: numpy, requests, cython,
zstandard), never with the repository on sys.path.

    python -P scripts/stock_user_path.py ZIP REPO_ROOT

Checks, in order (an AssertionError or any exception fails the run, exit code 1):
1. the environment is stock: none of the tools' extras (scipy, torch, trimesh, libigl, tqdm,
   matplotlib, pytest) can be imported;
2. the built extension ZIP installs with ``extensions.package_install_files`` (into the hermetic
   BLENDER_USER_RESOURCES the caller sets) and is loaded from there;
3. two bundled characters imported as a user would (glTF), a short action keyed on the slim one
   with its arms folding in front of it; ``bpy.ops.r2et.retarget(source=..., target=...)`` as a
   script calls it, on R²ET (the numpy backend: there is no torch) with the quality readout; then
   the same with a Bandai Namco BVH clip as the source (when the shared clips are there);
4. a balance slider re-blends the result; a batch retargets two actions;
5. the .blend is saved and opened again, the result and its cache are intact and re-blend.
Prints one line per step with its time, and the total.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

T0 = time.perf_counter()


def step(message: str, since: float) -> float:
    now = time.perf_counter()
    print(f"[stock] {message} ({now - since:.2f} s)", flush=True)
    return now


def _keys(action) -> dict:
    """(data_path, index) -> flat (frame, value) keys of every F-curve of ``action``'s slots."""
    import numpy as np
    from bpy_extras import anim_utils

    out = {}
    for slot in action.slots:
        bag = anim_utils.action_get_channelbag_for_slot(action, slot)
        if bag is None:
            continue
        for fc in bag.fcurves:
            co = np.empty(2 * len(fc.keyframe_points))
            fc.keyframe_points.foreach_get("co", co)
            out[(fc.data_path, fc.array_index)] = co
    return out


def _largest_change(a: dict, b: dict, bone: str) -> float:
    import numpy as np

    keys = [k for k in a if k[0].startswith(f'pose.bones["{bone}"].rotation')]
    assert keys and all(k in b for k in keys), bone
    return max(float(np.abs(a[k] - b[k]).max()) for k in keys)


def _animate(arm, name: str, amount: float, frames=range(1, 61, 6)) -> None:
    """Arms folding in front of the body, hands onto the belly (quaternion keys)."""
    import numpy as np

    import bpy

    if arm.animation_data is not None:
        arm.animation_data.action = None
    for i, f in enumerate(frames):
        a = amount * min(i, 6) / 6
        for bone, sign in (("LeftArm", 1.0), ("RightArm", -1.0)):
            pb = arm.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = (np.cos(a / 2), np.sin(a / 2) * 0.5, 0.0, sign * np.sin(a / 2) * 0.85)
            pb.keyframe_insert("rotation_quaternion", frame=f)
        for bone in ("LeftForeArm", "RightForeArm"):
            pb = arm.pose.bones[bone]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = (np.cos(a / 2), 0.0, np.sin(a / 2), 0.0)
            pb.keyframe_insert("rotation_quaternion", frame=f)
    arm.animation_data.action.name = name
    bpy.context.view_layer.update()


def _import_character(path: Path):
    import bpy

    before = set(bpy.data.objects)
    assert bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
    arms = [ob for ob in bpy.data.objects if ob not in before and ob.type == "ARMATURE"]
    assert len(arms) == 1, arms
    return arms[0]


def _bandai_clip(repo: Path, name: str) -> Path | None:
    """``name`` extracted from the shared Bandai Namco archive ($R2ET_SHARED, else
    <repo>/../shared) into a temporary folder; None when the archive is not there."""
    import tarfile

    shared = Path(os.environ.get("R2ET_SHARED") or repo.parent / "shared")
    archive = shared / "data" / "motions" / "bandai-namco" / "dataset-1-subset.tar.xz"
    if not archive.is_file():
        return None
    out = Path(tempfile.mkdtemp(prefix="r2et_stock_bvh_")) / name
    with tarfile.open(archive, "r:xz") as tar:
        member = next(m for m in tar if m.name.rsplit("/", 1)[-1] == name)
        out.write_bytes(tar.extractfile(member).read())
    return out


def main(zip_path: Path, repo: Path) -> None:
    t = T0
    # --- 1. a stock environment ----------------------------------------------------------------
    extras = ("scipy", "torch", "trimesh", "igl", "tqdm", "matplotlib", "pytest", "r2et_blender")
    present = [m for m in extras if importlib.util.find_spec(m) is not None]
    assert not present, f"not a stock Blender environment: {present} can be imported"
    import bpy

    assert os.environ.get("BLENDER_USER_RESOURCES"), "set BLENDER_USER_RESOURCES (hermetic)"
    t = step(f"stock: bpy {bpy.app.version_string}, numpy {importlib.import_module('numpy').__version__}, "
             f"no {', '.join(extras[:-1])}", t)

    # --- 2. install the zip ----------------------------------------------------------------------
    result = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default",
                                                      enable_on_install=True)
    assert result == {"FINISHED"}, result
    name = "bl_ext.user_default.r2et_blender"
    assert name in bpy.context.preferences.addons, "the extension was not enabled"
    ext = sys.modules.get(name) or importlib.import_module(name)
    where = Path(ext.__file__).resolve()
    assert Path(os.environ["BLENDER_USER_RESOURCES"]).resolve() in where.parents, where
    balance = importlib.import_module(f"{name}.blender.balance")
    methods = importlib.import_module(f"{name}.core.methods")
    t = step(f"installed {zip_path.name} at {where.parent}", t)

    # --- 3. a retarget as a script calls it ------------------------------------------------------
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 30
    src = _import_character(repo / "assets" / "characters" / "thin_woman.glb")
    tgt = _import_character(repo / "assets" / "characters" / "obese_man.glb")
    src.name, tgt.name = "Performer", "Hero"
    src.location.x, tgt.location.x = -0.7, 0.7
    _animate(src, "Fold", 2.4)  # deep enough to take the forearms into the obese body under Copy
    t = step("scene: thin_woman (animated) and obese_man imported", t)
    assert "r2et" in methods.available_methods(), methods.available_methods()
    settings = scene.r2et
    settings.method = "r2et"
    settings.show_readout = True
    assert bpy.ops.r2et.retarget(source=src.name, target=tgt.name) == {"FINISHED"}, settings.last_report
    report = settings.last_report
    assert report.startswith("r2et:"), report
    assert "penetration" in settings.last_readout and "→" in settings.last_readout, settings.last_readout
    result = tgt.animation_data.action
    assert result[balance.METHOD_KEY] == "r2et" and balance.CACHE_KEY in result
    run_keys = _keys(result)
    t = step(f"R²ET (numpy backend) with the readout: {report}", t)

    # --- 3b. the case: a Bandai Namco BVH clip onto the bulky character -------------------
    clip = _bandai_clip(repo, "dataset-1_bye_feminine_001.bvh")
    if clip is None:
        t = step("no Bandai Namco clips (set R2ET_SHARED): BVH step skipped", t)
    else:
        before = set(bpy.data.objects)
        assert bpy.ops.import_anim.bvh(filepath=str(clip), update_scene_fps=True) == {"FINISHED"}
        bvh = next(ob for ob in bpy.data.objects if ob not in before and ob.type == "ARMATURE")
        bvh.scale = (0.01, 0.01, 0.01)  # the clip is in centimetres
        keep = tgt.animation_data.action
        assert bpy.ops.r2et.retarget(source=bvh.name, target=tgt.name) == {"FINISHED"}, settings.last_report
        assert settings.last_report.startswith("r2et:") and "penetration" in settings.last_readout, settings.last_report
        assert "performer body fitted to the skeleton" in settings.last_report, settings.last_report  # from the zip's models/
        t = step(f"BVH {clip.name}: {settings.last_report}", t)
        tgt.animation_data.action = keep
        bpy.data.objects.remove(bvh)

    # --- 4. a slider, a batch --------------------------------------------------------------------
    tgt.r2et_balance.LeftArm.gain = 0.3
    assert tgt.r2et_balance.status == "", tgt.r2et_balance.status
    moved = _keys(result)
    assert _largest_change(moved, run_keys, "LeftArm") > 1e-3, "the slider did not re-blend"
    assert _largest_change(moved, run_keys, "RightArm") < 1e-6
    t = step("balance slider: LeftArm gain 0.3 re-blended the keys", t)
    _animate(src, "Reach", 0.9)
    assert bpy.ops.r2et.retarget_batch(source=src.name, target=tgt.name, actions="Fold,Reach") == {"FINISHED"}
    made = [a.name for a in bpy.data.actions if a.get(balance.METHOD_KEY) == "r2et"]
    assert any("Reach" in n for n in made) and sum("Fold" in n for n in made) >= 2, made
    t = step(f"batch: {settings.last_report}", t)

    # --- 5. save, open again ---------------------------------------------------------------------
    tgt.animation_data.action = result  # back to the first result, its slider set again
    tgt.r2et_balance.LeftArm.gain = 1.0
    tgt.r2et_balance.LeftArm.gain = 0.3
    assert tgt.r2et_balance.status == "" and _largest_change(_keys(result), moved, "LeftArm") < 1e-6
    saved = Path(tempfile.mkdtemp(prefix="r2et_stock_")) / "hero.blend"
    assert bpy.ops.wm.save_as_mainfile(filepath=str(saved)) == {"FINISHED"}
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "Hero" not in bpy.data.objects
    assert bpy.ops.wm.open_mainfile(filepath=str(saved)) == {"FINISHED"}
    tgt = bpy.data.objects["Hero"]
    result = tgt.animation_data.action
    assert result[balance.METHOD_KEY] == "r2et"
    cache = balance.load_cache(result)
    assert cache.num_frames == 55, cache.num_frames  # keys on frames 1 … 55
    assert abs(tgt.r2et_balance.LeftArm.gain - 0.3) < 1e-6, tgt.r2et_balance.LeftArm.gain
    reopened = _keys(result)
    assert _largest_change(reopened, moved, "LeftArm") < 1e-6
    tgt.r2et_balance.LeftArm.gain = 1.0
    assert tgt.r2et_balance.status == ""
    assert _largest_change(_keys(result), run_keys, "LeftArm") < 1e-4, "re-blend after reopening"
    t = step("saved, reopened: result, cache and sliders intact; re-blend works", t)
    print(f"[stock] user path OK in {time.perf_counter() - T0:.1f} s", flush=True)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python -P scripts/stock_user_path.py ZIP REPO_ROOT")
    main(Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve())
