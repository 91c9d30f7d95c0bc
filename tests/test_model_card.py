"""The model card is written from a weights file's metadata and a benchmark run."""
from __future__ import annotations

from pathlib import Path

from r2et_blender.training.model_card import bench_table, card


def _row(pen, contact):
    return {"penetration_pct": pen, "contact_cm": contact, "contact_kept_pct": 60.0, "semantic_x1000": 1.9,
            "mse": 0.1, "local_mse": 0.1, "jitter_vs_copy": 1.0, "fps": 1234.0}


def test_card_states_licence_numbers_and_provenance(tmp_path: Path):
    weights = tmp_path / "r2et_cpu.pt"
    weights.write_bytes(b"x" * 2000)
    meta = {"name": "R²ET (cpu preset)", "training_seconds": 3600.0, "stage_seconds": {"stage1": 1500.0, "stage2": 2100.0},
            "training_data": {"clips": 10, "frames": 1000, "windows": 50, "characters": ["a", "b"]},
            "train_config": {"preset": "cpu"}, "stages": [1, 2], "steps": 7200, "torch_threads": 2}
    results = {"windows": 28, "pairs": [["a", "b"]] * 42, "pairs_per_window": 6, "frame_step": 4,
               "methods": {"copy": {"all": _row(1.19, 3.13)}, "r2et": {"all": _row(1.02, 1.98)}}}
    text = card(meta, {"name": "cpu"}, results, weights, note="stage 1 from runs/v6")
    assert "Non-commercial use only" in text and "CC BY-NC 4.0" in text
    assert "60.0 min" in text and "stage 1 25.0 min, stage 2 35.0 min" in text
    assert "- Provenance: stage 1 from runs/v6" in text
    assert "| Copy | 1.19 | 3.13 |" in text and "| R²ET (full) | 1.02 | 1.98 |" in text
    assert "| R²ET w/oGW |" not in bench_table(results)      # only the rows the run has
    assert "Provenance" not in card(meta, {}, None, weights)
