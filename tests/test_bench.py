"""The benchmark: sanity of its measures and of the runner on small inputs."""
from __future__ import annotations

import json

import numpy as np
import pytest

from r2et_blender.core import metrics, quaternion as Q


@pytest.fixture(scope="module")
def bench_inputs(tmp_path_factory, bandai_clip):
    from conftest import export_test_character
    from r2et_blender.evaluation import cli

    out = tmp_path_factory.mktemp("bench_chars")
    files = [export_test_character(out / "slim.glb", convention="mixamo", rest="T", height=1.65, width_scale=0.85),
             export_test_character(out / "bulky.glb", convention="ue", rest="A", height=1.8, width_scale=1.6)]
    characters = cli.load_file_characters(files)
    motions = cli.load_file_motions([bandai_clip("dataset-1_bye_feminine_001.bvh")])
    return characters, motions, files


def test_copy_onto_itself_scores_zero(bench_inputs):
    from r2et_blender.evaluation import runner

    characters, motions, _ = bench_inputs
    res = runner.evaluate(motions, characters, ["copy"], pairs=[("slim", "slim")], max_windows=1,
                          frame_step=20, progress=False)
    row = res["methods"]["copy"]["all"]
    assert row["mse"] == pytest.approx(0, abs=1e-9) and row["local_mse"] == pytest.approx(0, abs=1e-9)
    assert row["semantic_x1000"] == pytest.approx(0, abs=1e-9)
    assert row["jitter_vs_copy"] == pytest.approx(1.0)


def test_broken_method_penetrates_more(bench_inputs):
    from r2et_blender.evaluation import runner
    from r2et_blender.evaluation.sanity import ArmsIntoBody

    from r2et_blender.core.demo_motion import demo_motion

    characters, _, _ = bench_inputs
    # The demo's first window walks with the arms hanging: pushed 30° in, they enter the torso.
    demo = runner.BenchMotion("demo", "", demo_motion(characters[0].character.offsets))
    res = runner.evaluate([demo], characters, ["copy", "arms_in"], pairs=[("slim", "bulky")], max_windows=1,
                          frame_step=6, progress=False, extra_methods={"arms_in": ArmsIntoBody()})
    copy = res["methods"]["copy"]["all"]
    broken = res["methods"]["arms_in"]["all"]
    assert broken["penetration_pct"] > 2 * copy["penetration_pct"] + 5.0
    for arm in ("left_arm", "right_arm"):
        assert broken["penetration_by_limb_pct"][arm] > 2 * copy["penetration_by_limb_pct"][arm] + 10.0
    assert broken["mse"] > 0.01


def test_tpose_rest_scores_no_penetration(bench_inputs):
    """Seams (limb vertices already inside the torso at rest) do not count: the T-pose scores ~0 %."""
    characters, _, _ = bench_inputs
    for c in characters:
        rot = Q.identity((1, 22))
        posed, _ = metrics.pose_mesh(c.geo, rot, c.character.offsets[None, 0], c.character.offsets)
        m = metrics.mesh_measures(c.geo, posed)
        total = sum(v.sum() for v in m.inside.values()) / sum(m.counted.values())
        assert 100 * total < 0.1


def test_penetration_matches_brute_force():
    """Fast winding number vs the exact solid-angle sum on a small closed mesh: within 0.5 points."""
    import trimesh

    body = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.45, 0.45, size=(3000, 3))
    fast = metrics.winding_number(body.vertices, body.faces, points) > 0.5
    exact = metrics.winding_number_exact(body.vertices, body.faces, points) > 0.5
    assert abs(100 * fast.mean() - 100 * exact.mean()) < 0.5
    r = np.linalg.norm(points, axis=1)
    clear = np.abs(r - 0.3) > 0.02  # away from the faceted surface the sphere decides
    assert np.array_equal(exact[clear], r[clear] < 0.3)


def test_cli_writes_results_tables_and_plots(bench_inputs, tmp_path, bandai_clip):
    from r2et_blender.cli import main

    _, _, files = bench_inputs
    pairs = tmp_path / "pairs.json"
    pairs.write_text(json.dumps([["slim", "bulky"]]))
    out = tmp_path / "bench"
    rc = main(["bench", "--motions", str(bandai_clip("dataset-1_bye_feminine_001.bvh")), "--characters",
               *map(str, files), "--pairs", str(pairs), "--methods", "copy,copy_raw_root", "--max-windows", "1",
               "--frame-step", "10", "--out", str(out), "--quiet"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert set(res["methods"]) == {"copy", "copy_raw_root"}
    assert res["methods"]["copy"]["all"]["fps"] > 0
    md = (out / "results.md").read_text()
    assert "| copy |" in md and "Pen. %" in md
    for png in ("penetration_by_limb.png", "left_hand_height.png", "contact_sheet.png"):
        assert (out / png).stat().st_size > 1000
    # a second run of another method on the same protocol, then one table of both (merge only)
    out2 = tmp_path / "bench_optim"
    common = ["--motions", str(bandai_clip("dataset-1_bye_feminine_001.bvh")), "--characters", *map(str, files),
              "--pairs", str(pairs), "--max-windows", "1", "--frame-step", "10", "--quiet", "--no-render"]
    assert main(["bench", *common, "--methods", "copy_raw_root", "--out", str(out2)]) == 0
    both = tmp_path / "both"
    assert main(["bench", "--methods", "none", "--merge", str(out / "results.json"), str(out2 / "results.json"),
                 "--out", str(both)]) == 0
    merged = json.loads((both / "results.json").read_text())
    assert set(merged["methods"]) == {"copy", "copy_raw_root"}
    assert merged["methods"]["copy"] == res["methods"]["copy"]
    assert "| copy_raw_root |" in (both / "results.md").read_text()
    assert main(["bench", "--methods", "none", "--out", str(both)]) == 1


def test_optim_baseline_improves_on_copy(bench_inputs):
    """The per-clip optimisation lowers the semantic error and does not add penetration."""
    import torch

    from r2et_blender.evaluation import runner
    from r2et_blender.core.demo_motion import demo_motion
    from r2et_blender.training.optim import OptimRetarget

    torch.set_num_threads(1)
    characters, _, _ = bench_inputs
    demo = runner.BenchMotion("demo", "", demo_motion(characters[0].character.offsets))
    res = runner.evaluate([demo], characters, ["copy", "optim"], pairs=[("slim", "bulky")], max_windows=1,
                          frame_step=10, progress=False, extra_methods={"optim": OptimRetarget(iterations=25)})
    copy, optim = res["methods"]["copy"]["all"], res["methods"]["optim"]["all"]
    assert optim["semantic_x1000"] < copy["semantic_x1000"]
    assert optim["penetration_pct"] <= copy["penetration_pct"] + 0.05
    assert optim["mse"] > 0  # it did move away from Copy


def test_method_registry_without_weights_offers_copy_and_optim():
    from r2et_blender.evaluation import runner
    from r2et_blender.core import methods

    runner.register_tool_methods()  # the benchmark's own baseline, never the add-on's
    names = methods.available_methods()
    assert {"copy", "copy_raw_root", "optim"} <= set(names)
    chosen, note = methods.resolve_method("auto")
    assert (chosen == "r2et") == ("r2et" in names)
    if chosen == "copy":
        assert "Copy" in note


def test_merge_results_joins_methods_of_one_protocol_only():
    import pytest
    from r2et_blender.evaluation.cli import merge_results

    base = {"windows": 3, "pairs_per_window": 2, "frame_step": 4, "pairs": [["a", "b"]], "motions": [],
            "methods": {"copy": {"all": {"x": 1}}}, "traces": {"copy": {}}, "wall_seconds": 2.0}
    other = dict(base, methods={"optim": {"all": {"x": 2}}, "copy": {"all": {"x": 9}}}, traces={"optim": {}},
                 wall_seconds=5.0)
    merged = merge_results(base, other)
    assert set(merged["methods"]) == {"copy", "optim"}
    assert merged["methods"]["copy"]["all"]["x"] == 1          # the new run wins
    assert set(merged["traces"]) == {"copy", "optim"} and merged["wall_seconds"] == 7.0
    with pytest.raises(ValueError, match="frame_step"):
        merge_results(base, dict(other, frame_step=2))


def test_action_group_of_clip_names():
    from r2et_blender.evaluation import runner

    assert runner.action_group("dataset-1_raise-up-both-hands_feminine_016@40") == "raise-up-both-hands"
    assert runner.action_group("dataset-2_run_youthful_006") == "run"
    assert runner.action_group("walk_hero") is None and runner.action_group("demo") is None
