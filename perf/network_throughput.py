"""Benchmark: the R²ET networks alone, batched, against this machine's float32 matrix-multiply limit.

Run: .venv/bin/python perf/network_throughput.py [--frames 1000] [--repeat 5] [--threads 1]
     [--backends torch,numpy] [--matmul-size 1024]

Counts the networks' FLOPs per frame (multiply-adds of every matrix product, 2 FLOPs each, with
``torch.utils.flop_counter`` on one forward pass of ``--frames`` frames; the numpy backend runs
the same products), measures the float32 matrix-multiply throughput (GFLOP/s, best of
``--repeat`` square ``--matmul-size`` products) of each backend on ``--threads`` threads, and
times the networks' forward pass (ΔF_s, ΔF_g, F_w and the blend, one batch of ``--frames``
frames, no contact geometry: the absent features) per backend. The limit is throughput ÷
FLOPs per frame; the ratio is the frames/s reached against it. Also prints the throughput at
the networks' own product shapes (rows = frames or frames × 22 tokens) so that a gap can be
traced to small products. Weights: the bundled ``models/r2et_cpu.pt`` (its ``.npz`` for numpy)
when present, else a randomly initialised cpu-preset network (the FLOPs and speed are the same).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def _args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="threads of torch and of numpy's BLAS (2: both cores)")
    ap.add_argument("--backends", default="torch,numpy")
    ap.add_argument("--matmul-size", type=int, default=1024)
    return ap.parse_args()


ARGS = _args() if __name__ == "__main__" else None
if ARGS is not None:  # the BLAS reads its thread count when numpy is first imported
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(ARGS.threads)
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _env import ROOT  # noqa: E402  (Blender user folder, cache, sys.path: perf/_env.py)

import numpy as np  # noqa: E402
import torch  # noqa: E402


def best_of(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def matmul_gflops(backend: str, m: int, k: int, n: int, repeat: int) -> float:
    """Float32 GFLOP/s of an (m, k) @ (k, n) product on ``backend``."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((m, k), dtype=np.float32), rng.standard_normal((k, n), dtype=np.float32)
    if backend == "torch":
        ta, tb = torch.from_numpy(a), torch.from_numpy(b)
        seconds = best_of(lambda: ta @ tb, repeat)
    else:
        seconds = best_of(lambda: a @ b, repeat)
    return 2.0 * m * k * n / seconds / 1e9


def inputs(frames: int):
    rng = np.random.default_rng(1)
    q = rng.standard_normal((1, frames, 22, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    gamma = (0.1 * rng.standard_normal((2, 1, 22, 3))).astype(np.float32)
    phi = (0.05 * rng.standard_normal((2, 1, 22, 3))).astype(np.float32)
    return q, gamma[0], gamma[1], phi[0], phi[1]


def load_networks():
    from r2et_blender.r2et import variants
    from r2et_blender.r2et.config import preset_config
    from r2et_blender.r2et.model_io import export_numpy, load_model
    from r2et_blender.r2et.numpy_networks import NumpyR2ET
    from r2et_blender.r2et.torch_model import R2ET

    pt = variants.bundled(variants.BUNDLED_WEIGHTS)
    if pt is not None:
        model, label = load_model(pt)[0], f"bundled {pt.name}"
    else:
        torch.manual_seed(0)
        model, label = R2ET(preset_config("cpu")).eval(), "RANDOM cpu preset (speed only)"
    npz = variants.bundled(variants.BUNDLED_NUMPY_WEIGHTS) if pt is not None else None
    if npz is None:
        npz = export_numpy(Path(tempfile.mkdtemp()) / "r2et.npz", model)
    return model, NumpyR2ET.load(npz), label


def count_flops(model, x) -> tuple[int, dict]:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(*(torch.from_numpy(a) for a in x))
    per_op = {str(k).split(".")[-1]: int(v) for k, v in counter.get_flop_counts()["Global"].items()}
    return int(counter.get_total_flops()), per_op


def main() -> None:
    args = ARGS
    torch.set_num_threads(args.threads)
    model, net, label = load_networks()
    x = inputs(args.frames)
    total, per_op = count_flops(model, x)
    per_frame = total / args.frames
    c = model.config
    print(f"R²ET networks ({label}; preset {c.name}, {sum(p.numel() for p in model.parameters()):,} parameters): "
          f"{per_frame / 1e6:.2f} MFLOP per frame ({', '.join(f'{k} {v / total:.0%}' for k, v in per_op.items())}); "
          f"{args.frames} frames per batch, {args.threads} thread(s), best of {args.repeat}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    wq, token = c.q_width, c.q_token
    shapes = {  # (rows, inner, cols) of typical products of the forward pass
        f"square {args.matmul_size}": (args.matmul_size,) * 3,
        "ΔF_s tokens (frames×22, width→3·width)": (args.frames * 22, wq, 3 * wq),
        "ΔF_s token MLP (frames×22, width→mlp)": (args.frames * 22, wq, c.q_mlp),
        "ΔF_g/F_w first layer (frames, 22·10+→hidden)": (args.frames, 236, c.gate_hidden[0]),
        "attention scores (22, d/h, 22) per frame and head": (22, wq // c.q_heads, 22),
    }
    del token
    for backend in [b.strip() for b in args.backends.split(",") if b.strip()]:
        peak = matmul_gflops(backend, *shapes[f"square {args.matmul_size}"], args.repeat)
        if backend == "torch":
            tx = [torch.from_numpy(a) for a in x]

            def run():
                with torch.no_grad():
                    model(*tx)
        else:
            def run():
                net.forward(*x, strength=1.0)
        seconds = best_of(run, args.repeat)
        if c.semantic_inputs:  # ΔF_s's input features (forward kinematics, no products): part of the pass
            from r2et_blender.core import semantic_inputs
            from r2et_blender.r2et.torch_inputs import semantic_inputs_torch

            if backend == "torch":
                features = best_of(lambda: semantic_inputs_torch(tx[0], tx[1], tx[2]), args.repeat)
            else:
                features = best_of(lambda: semantic_inputs.semantic_inputs(x[0], x[1][:, None], x[2][:, None]),
                                   args.repeat)
        fps = args.frames / seconds
        limit = peak * 1e9 / per_frame
        print(f"{backend:6s} matmul {peak:7.1f} GFLOP/s (square {args.matmul_size}) → limit {limit:9,.0f} frames/s; "
              f"networks {fps:9,.0f} frames/s ({seconds * 1000:.1f} ms per {args.frames} frames, "
              f"{per_frame * fps / 1e9:.1f} GFLOP/s) = {fps / limit:.0%} of the limit"
              + (f"; of it the semantic input features {features * 1000:.1f} ms" if c.semantic_inputs else ""))
        for name, (m, k, n) in list(shapes.items())[1:]:
            print(f"        {name}: {matmul_gflops(backend, m, k, n, args.repeat):.1f} GFLOP/s")


if __name__ == "__main__":
    main()
