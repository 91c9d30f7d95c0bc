"""``train`` under torchrun: two CPU worker processes (gloo) against one process, on the tiny
synthetic run (:mod:`r2et_blender.training.synthetic_run`). Stage 2 is compared step by step (its
discriminator is frozen in eval mode, dropout and the random gate replacement are off, so two workers sharing the global
batch must give one process's losses up to the order of float sums); the two-worker run also
resumes a checkpoint that one process wrote, so resume across a changed number of workers is
tested on the way.
"""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from r2et_blender.training import synthetic_run  # noqa: E402
from r2et_blender.training.trainer import Trainer  # noqa: E402


def _losses(path) -> dict[int, float]:
    with open(path / "losses.csv", newline="") as fh:
        return {int(r["step"]): float(r["total"]) for r in csv.DictReader(fh)}


class _Stop(Exception):
    pass


def test_two_workers_train_as_one_process(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    args = ["--steps", "3", "--batch", "8"]
    assert synthetic_run.main(["--out", str(tmp_path / "s1"), *args, "--stage", "1"]) == 0
    for name in ("one", "two"):
        (tmp_path / name).mkdir()
        shutil.copy(tmp_path / "s1" / "stage1.pt", tmp_path / name / "stage1.pt")
    stage2 = [*args, "--stage", "2", "--epochs", "2"]
    # One process, both epochs of stage 2: the reference.
    assert synthetic_run.main(["--out", str(tmp_path / "one"), *stage2]) == 0
    # One process again, stopped after its first epoch's checkpoint ...
    write = Trainer._write_checkpoint

    def stop_after_first(self, state, path=None):
        write(self, state, path)
        if path is None and state["epoch"] == 1:
            raise _Stop

    monkeypatch.setattr(Trainer, "_write_checkpoint", stop_after_first)
    with pytest.raises(_Stop):
        synthetic_run.main(["--out", str(tmp_path / "two"), *stage2])
    monkeypatch.undo()
    # ... and resumed by two torchrun workers for the second epoch.
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                           "-m", "r2et_blender.training.synthetic_run", "--out", str(tmp_path / "two"), *stage2,
                           "--resume"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("resuming") == 1  # rank 0 logs, the other rank is silent
    one, two = _losses(tmp_path / "one"), _losses(tmp_path / "two")
    assert sorted(one) == sorted(two) and len(one) == 6
    np.testing.assert_allclose([two[k] for k in sorted(two)], [one[k] for k in sorted(one)], rtol=1e-4)
    a = Trainer.read_checkpoint(tmp_path / "one" / "checkpoint.pt")["model"]
    b = Trainer.read_checkpoint(tmp_path / "two" / "checkpoint.pt")["model"]
    changed = [k for k in a if k.startswith("gate.") and not torch.equal(a[k], torch.zeros_like(a[k]))]
    assert changed
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5)


def test_a_batch_that_does_not_split_is_one_error(monkeypatch):
    from r2et_blender.core.errors import R2ETError
    from r2et_blender.training import distributed

    class Three(distributed.Workers):
        def __init__(self):  # no process group: only the batch check is tested
            self.rank, self.world, self.is_main = 0, 3, True

    motions, chars = synthetic_run.synthetic_data()
    with pytest.raises(R2ETError, match="a batch of 8 does not split over 3 workers"):
        Trainer(synthetic_run.tiny_config(1, 8), "unused", motions, chars, progress=False, workers=Three())
