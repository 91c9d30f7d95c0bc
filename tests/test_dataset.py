"""The dataset builder on a small subset: counts, windows, caching, and the scene-reader path."""
from __future__ import annotations

import re

import numpy as np
import pytest

from r2et_blender.dataset import build as B


def test_windows_stay_inside_clips():
    lengths = np.array([50, 60, 130, 121])
    w = B.windows(lengths, 60, 30, cover_end=True)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    clip = np.searchsorted(starts, w, side="right") - 1
    assert np.all(w + 60 <= starts[clip] + lengths[clip])
    assert np.all(clip >= 1)  # the 50-frame clip has none
    assert list(w[clip == 2] - starts[2]) == [0, 30, 60, 70]
    e = B.windows(lengths, 120, 120)
    assert list(e) == [starts[2], starts[3]]


@pytest.fixture(scope="module")
def small_build(shared_dir, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    counts = B.build(shared_dir, cache, limit=4, jobs=2, progress=False, splits=("val",))
    return cache, counts


def _bvh_frames(path):
    return int(re.search(r"Frames:\s*(\d+)", path.read_text()).group(1))


def test_counts_match_the_files(small_build):
    cache, counts = small_build
    c = counts["val"]
    files = sorted((cache / "bandai" / "dataset-1-subset").glob("*.bvh"))[:4]
    lengths = [_bvh_frames(f) for f in files]  # the clips are 30 fps: one sample per BVH frame
    assert c.clips == 4 and c.frames == sum(lengths)
    assert c.eval_windows == sum(n // 120 for n in lengths)
    with np.load(cache / "dataset" / "val.npz") as z:
        assert z["rotations"].shape == (c.frames, 22, 4) and z["velocity"].shape == (c.frames, 4)
        assert list(z["clip_lengths"]) == lengths
        assert len(z["train_windows"]) == c.train_windows and len(z["eval_windows"]) == c.eval_windows
        assert np.allclose(np.linalg.norm(z["rotations"], axis=-1), 1, atol=1e-5)
        # Root motion is plausible for human capture: under 0.5 m and 0.5 rad per frame.
        assert np.abs(z["velocity"][:, :3]).max() < 0.5 and np.abs(z["velocity"][:, 3]).max() < 0.5
        assert z["fps"] == 30
    assert "val: 4 clips" in c.line()


def test_rebuild_uses_the_cache(small_build, shared_dir):
    cache, counts = small_build
    again = B.build(shared_dir, cache, limit=4, jobs=1, progress=False, splits=("val",))
    assert again["val"] == counts["val"]
    # One more clip: only that one is read.
    clip_dir = cache / "dataset" / "clips"
    before = set(clip_dir.glob("*.npz"))
    B.build(shared_dir, cache, limit=5, jobs=1, progress=False, splits=("val",))
    assert len(set(clip_dir.glob("*.npz")) - before) == 1


def test_clip_matches_the_scene_reader(small_build, empty_scene):
    """The cached arrays are exactly what the scene reader gives (one data path)."""
    from r2et_blender.core import root_motion
    from r2et_blender.dataset import bandai

    cache, _ = small_build
    path = sorted((cache / "bandai" / "dataset-1-subset").glob("*.bvh"))[0]
    motion, rig, _ = B.read_clip(path, B._TEMPLATE)
    # Every clip of the shared skeleton uses the template's T-pose (same T-pose bone orientations).
    from r2et_blender.core import quaternion as Q

    tmpl = B._TEMPLATE[1]
    assert rig.reference.startswith("template")
    t_clip = Q.multiply(rig.alignment, rig.rest_rotations)
    t_tmpl = Q.multiply(tmpl.alignment, tmpl.rest_rotations)
    assert np.degrees(Q.angle_between(t_clip[1:], t_tmpl[1:])).max() < 1e-3
    fm = root_motion.to_facing(motion.rotations, motion.root_positions, motion.offsets)
    cached = next((cache / "dataset" / "clips").glob(f"{path.stem}.*.npz"))
    with np.load(cached) as z:
        assert np.allclose(z["rotations"], fm.rotations, atol=1e-6)
        assert np.allclose(z["velocity"], fm.velocity, atol=1e-6)
    assert bandai.TEMPLATE_CLIP.startswith("dataset-2")


def test_character_tensors_from_a_bundled_character(tmp_path):
    """Per-character tensors through the scene reader, cached by file content."""
    from pathlib import Path

    from r2et_blender.core import body, skeleton as S
    from r2et_blender.dataset import characters as C

    glb = Path(__file__).resolve().parents[1] / "assets" / "characters" / "stocky_man.glb"
    (t,) = C.build_characters([glb], tmp_path, progress=False)
    assert t.name == "stocky_man" and t.split == "val"
    assert t.offsets.shape == (22, 3) and t.present.all() and t.phi.shape == (22, 3)
    assert t.weights.shape == (len(t.vertices), 22) and np.allclose(t.weights.sum(1), 1, atol=1e-5)
    assert set(t.vertex_sets) == set(S.VERTEX_SETS) and len(t.vertex_sets["hands"]) > 0
    assert t.fields.num_parts >= 4
    assert 1.2 < t.height < 2.1  # the reference height: Hips→Head chain + left leg bone lengths
    # Cached: a second call loads the same file without rebuilding.
    cached = list((tmp_path / "dataset" / "characters").glob("stocky_man.*.npz"))
    assert len(cached) == 1
    mtime = cached[0].stat().st_mtime
    (again,) = C.build_characters([glb], tmp_path, progress=False)
    assert cached[0].stat().st_mtime == mtime and np.array_equal(again.vertices, t.vertices)
    assert isinstance(again.fields, body.BodyFields)
