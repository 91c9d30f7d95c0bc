"""The torch-free R²ET backend (r2et_blender.r2et.numpy_networks) against the torch model."""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from r2et_blender.core import methods  # noqa: E402
from r2et_blender.r2et import model_io  # noqa: E402
from r2et_blender.core import skeleton as S  # noqa: E402
from r2et_blender.core.body import shape_descriptor  # noqa: E402
from r2et_blender.core.errors import R2ETError  # noqa: E402
from r2et_blender.r2et import variants  # noqa: E402
from r2et_blender.r2et.config import preset_config  # noqa: E402
from r2et_blender.r2et.methods import NumpyR2ETMethod, R2ETMethod  # noqa: E402
from r2et_blender.r2et.model_io import export_numpy  # noqa: E402
from r2et_blender.r2et.numerics import erf, sinusoidal_encoding  # noqa: E402
from r2et_blender.r2et.numpy_networks import NumpyR2ET  # noqa: E402
from r2et_blender.r2et.torch_model import R2ET  # noqa: E402
from r2et_blender.r2et.torch_networks import Normalization  # noqa: E402
from r2et_blender.core.types import Character, Motion  # noqa: E402

J = S.NUM_JOINTS
TOL = 1e-5
PUSH_TOL = 1e-4
"""For what the push-out moved (q^{γ+φ} and the result): its iterations stop where every sample
point is within 2 mm of its target and it has an active set of points, so the backends' 1e-7
difference can end one frame's steps in another place (4e-5 seen on the random poses here)."""
REPO = Path(__file__).resolve().parent.parent


# ----------------------------------------------------------------------------- helpers


def tpose_offsets(scale: float = 1.0, arm: float = 1.0) -> np.ndarray:
    o = np.zeros((J, 3))
    o[0] = (0, 0.95, 0)
    o[1:6] = [(0, 0.10, 0), (0, 0.12, 0), (0, 0.12, 0), (0, 0.14, 0), (0, 0.10, 0)]
    ix = S.JOINT_INDEX
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        o[ix[side + "UpLeg"]] = (sx * 0.09, -0.05, 0)
        o[ix[side + "Leg"]] = (0, -0.42, 0)
        o[ix[side + "Foot"]] = (0, -0.40, 0)
        o[ix[side + "ToeBase"]] = (0, -0.06, 0.12)
        o[ix[side + "Shoulder"]] = (sx * 0.05, 0.10, 0)
        o[ix[side + "Arm"]] = (sx * 0.12 * arm, 0, 0)
        o[ix[side + "ForeArm"]] = (sx * 0.27 * arm, 0, 0)
        o[ix[side + "Hand"]] = (sx * 0.25 * arm, 0, 0)
    return o * scale


def unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def near_identity(rng, shape, spread=0.3) -> np.ndarray:
    q = rng.normal(size=shape + (4,)) * spread
    q[..., 0] += 1.0
    return unit(q)


def any_rotation(rng, shape) -> np.ndarray:
    """Uniform random unit quaternions: about half of them have w < 0."""
    return unit(rng.normal(size=shape + (4,)))


def real_normalization(seed: int = 0) -> Normalization:
    """Statistics like those of real data: rotations around per-joint means, varied skeletons,
    shapes in [0, 0.5]; a few joints never vary in some components (std → 1)."""
    rng = np.random.default_rng(seed)
    rot = near_identity(rng, (500, J), 0.3)
    rot[:, 0, 1:] = 0.0  # a component that never varies
    rot[:, 0, 0] = 1.0
    offs = tpose_offsets()[None] * rng.uniform(0.8, 1.25, size=(40, 1, 1))
    offs += rng.normal(scale=0.01, size=offs.shape)
    shapes = rng.uniform(0.0, 0.5, size=(40, J, 3))
    return Normalization.from_data(rot, offs, shapes)


def random_model(preset: str = "cpu", seed: int = 0, scale: float = 0.05) -> R2ET:
    """A model whose every parameter is moved off its initialisation (the shape module is no
    longer the identity), in eval mode."""
    torch.manual_seed(seed)
    model = R2ET(preset_config(preset), real_normalization(seed))
    g = torch.Generator().manual_seed(seed + 100)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * scale)
    return model.eval()


def inputs(rng, b: int, t: int):
    n_any = (t + 1) // 2
    q = np.concatenate([any_rotation(rng, (b, n_any, J)), near_identity(rng, (b, t - n_any, J))], axis=1)
    ga = tpose_offsets()[None] * rng.uniform(0.8, 1.25, size=(b, 1, 1)) + rng.normal(scale=0.01, size=(b, J, 3))
    gb = tpose_offsets()[None] * rng.uniform(0.7, 1.3, size=(b, 1, 1)) + rng.normal(scale=0.01, size=(b, J, 3))
    pa = rng.uniform(0, 0.5, size=(b, J, 3))
    pb = rng.uniform(0, 0.5, size=(b, J, 3))
    return tuple(x.astype(np.float32) for x in (q, ga, gb, pa, pb))


def torch_forward(model: R2ET, args, dtype=torch.float32):
    with torch.no_grad():
        return model(*(torch.as_tensor(x, dtype=dtype) for x in args))


def max_diff(out_t, out_n, keys=("q_sem", "q_shape", "w", "dq_s", "dq_g")) -> dict[str, float]:
    return {k: float(np.abs(getattr(out_t, k).double().numpy() - out_n[k]).max()) for k in keys}


@pytest.fixture(scope="module")
def cpu_model(tmp_path_factory):
    model = random_model("cpu", seed=3)
    path = export_numpy(tmp_path_factory.mktemp("npz") / "r2et_cpu.npz", model)
    return model, path


def synthetic_motion(t: int = 30, seed: int = 0, source: Character | None = None) -> Motion:
    rng = np.random.default_rng(seed)
    offsets = tpose_offsets(1.0)
    root = offsets[0] + np.stack([np.zeros(t), 0.02 * np.sin(np.arange(t) / 5), 0.03 * np.arange(t)], axis=1)
    rot = np.concatenate([near_identity(rng, (t - 5, J)), any_rotation(rng, (5, J))])
    return Motion(name="synthetic", rotations=rot, root_positions=root, fps=30.0, offsets=offsets,
                  extra_rotations={"LeftHandIndex1": near_identity(rng, (t,), 0.2)}, source=source)


def synthetic_character(with_mesh: bool = True, seed: int = 0, scale: float = 1.2, arm: float = 0.9) -> Character:
    offsets = tpose_offsets(scale, arm=arm)
    if not with_mesh:
        return Character(name="bare", offsets=offsets, present=np.ones(J, bool))
    rng = np.random.default_rng(seed)
    pos = np.zeros((J, 3))
    for j in range(J):
        p = S.PARENTS[j]
        pos[j] = offsets[j] + (pos[p] if p >= 0 else 0)
    joint = np.repeat(np.arange(J), 30)
    verts = (pos[joint] + rng.normal(scale=0.05, size=(len(joint), 3))).astype(np.float32)
    weights = np.zeros((len(joint), J), np.float32)
    weights[np.arange(len(joint)), joint] = 1.0
    faces = np.arange(len(joint) - len(joint) % 3, dtype=np.int32).reshape(-1, 3)
    return Character(name="blob", offsets=offsets, present=np.ones(J, bool), vertices=verts, faces=faces,
                     weights=weights)


# ----------------------------------------------------------------------------- numerics


def test_erf_and_positional_encoding():
    x = np.concatenate([np.linspace(-7, 7, 4001), [0.0, -0.0, 1.0, -1.0, 6.0, -6.0, 30.0, -30.0]])
    ref = np.array([math.erf(v) for v in x])
    assert np.abs(erf(x) - ref).max() < 1e-15
    from r2et_blender.r2et.torch_networks import SkeletonAwareModule

    pe = SkeletonAwareModule(preset_config("cpu")).positional
    assert np.array_equal(sinusoidal_encoding(J, pe.shape[1]), pe.numpy())


# ----------------------------------------------------------------------------- forward pass


def test_forward_matches_torch_cpu_preset(cpu_model):
    model, path = cpu_model
    net = NumpyR2ET.load(path)
    assert net.dtype == np.float32 and net.strength == model.config.strength  # float32 by default
    net64 = net.astype(np.float64)
    rng = np.random.default_rng(0)
    for b, t in ((1, 1), (3, 12), (1, 200)):
        args = inputs(rng, b, t)
        assert (args[0][..., 0] < 0).any()  # negative-w inputs are covered
        out_t = torch_forward(model, args)
        out_n = net.forward(*args, strength=1.0)
        assert out_n["q_sem"].dtype == out_n["w"].dtype == np.float32
        assert set(out_n) >= {"q_copy", "q_sem", "q_shape", "w"}
        diffs = max_diff(out_t, out_n, ("q_sem", "q_shape", "w", "dq_s", "dq_g", "q"))
        assert max(diffs.values()) < TOL, diffs
        assert np.array_equal(out_n["q_copy"], args[0])
        # In float64, against the same torch model in float64, the two agree to rounding: every
        # quirk is reproduced, the margin above is only float32 arithmetic.
        out_64 = net64.forward(*args, strength=1.0)
        assert out_64["q_sem"].dtype == np.float64
        exact = max_diff(torch_forward(copy.deepcopy(model).double(), args, torch.float64), out_64)
        assert max(exact.values()) < 1e-10, exact
        assert max(max_diff(out_t, out_64).values()) < TOL
    # The shape module really moves the limbs, and the gate is not constant.
    limbs = list(S.SHAPE_JOINTS)
    assert np.abs(out_n["q_shape"][:, :, limbs] - out_n["q_sem"][:, :, limbs]).max() > 1e-2
    assert out_n["w"].std() > 1e-3


def test_float32_gelu():
    """The float32 GELU (A&S erf, torch's CPU form) against the exact one: Φ within 3e-7
    (A&S's 0.75e-7 plus float32 rounding), everywhere (tails included)."""
    from r2et_blender.r2et.numerics import gelu

    x32 = np.concatenate([np.linspace(-12, 12, 100001), [0.0, -0.0, 1e-30, -1e-30, 40.0, -40.0, -1e4]]
                         ).astype(np.float32)
    x = x32.astype(np.float64)
    ref = np.array([v * 0.5 * math.erfc(-v / math.sqrt(2.0)) for v in x])  # erfc: no cancellation
    g = gelu(x32)
    assert g.dtype == np.float32 and g.shape == x.shape
    assert np.all(np.abs(g - ref) <= 3e-7 * np.abs(x) + 1e-30)
    assert np.abs(gelu(x) - ref).max() < 1e-14  # float64: Cephes erf
    assert np.abs(g - torch.nn.functional.gelu(torch.as_tensor(x32)).numpy()).max() < 2e-6


def test_sign_of_input_does_not_matter_and_frames_are_independent(cpu_model):
    net = NumpyR2ET.load(cpu_model[1])
    rng = np.random.default_rng(1)
    q, ga, gb, pa, pb = inputs(rng, 2, 6)
    a = net.forward(q, ga, gb, pa, pb)
    flipped = net.forward(-q, ga, gb, pa, pb)
    # Δq_s and the gate see the canonicalised input; q_sem = q_A ⊗ Δq_s flips with q_A.
    assert np.allclose(flipped["dq_s"], a["dq_s"], atol=1e-12)
    assert np.allclose(flipped["q_sem"], -a["q_sem"], atol=1e-12)
    assert np.allclose(flipped["w"], a["w"], atol=1e-12)
    one = net.forward(q[:1, 2:3], ga[:1], gb[:1], pa[:1], pb[:1])
    assert np.allclose(one["q_shape"][0, 0], a["q_shape"][0, 2], atol=1e-6)  # float32: BLAS blocking differs with the batch size
    with pytest.raises(ValueError, match="q_A"):
        net.forward(q[0], ga, gb, pa, pb)
    with pytest.raises(ValueError, match="gamma_B"):
        net.forward(q, ga, gb[:1], pa, pb)


def test_untrained_shape_module_is_identity(tmp_path):
    torch.manual_seed(0)
    model = R2ET(preset_config("cpu"), real_normalization(1)).eval()
    net = NumpyR2ET.load(export_numpy(tmp_path / "m.npz", model))
    args = inputs(np.random.default_rng(2), 1, 4)
    out = net.forward(*args)
    assert np.abs(out["q_shape"] - out["q_sem"]).max() < 1e-6
    assert max(max_diff(torch_forward(model, args), out).values()) < TOL


def test_forward_matches_torch_paper_preset(tmp_path):
    model = random_model("paper", seed=5, scale=0.03)
    net = NumpyR2ET.load(export_numpy(tmp_path / "paper.npz", model))
    args = inputs(np.random.default_rng(3), 2, 4)
    diffs = max_diff(torch_forward(model, args), net.forward(*args))
    assert max(diffs.values()) < TOL, diffs


def _bundled(name: str) -> Path | None:
    return next((p for p in (REPO / "r2et_blender" / "models" / name, REPO / "models" / name) if p.is_file()), None)


def test_bundled_model_agrees(tmp_path):
    """The shipped weights: the numpy backend matches the torch one within 1e-5, and a shipped
    .npz holds exactly the .pt's weights (not a stale export)."""
    pt = _bundled(variants.BUNDLED_WEIGHTS)
    if pt is None:
        pytest.skip(f"no bundled {variants.BUNDLED_WEIGHTS}")
    model, _config, _meta = model_io.load_model(pt)
    shipped = _bundled(Path(variants.BUNDLED_WEIGHTS).with_suffix(".npz").name)
    exported = export_numpy(tmp_path / "bundled.npz", model)
    if shipped is not None:
        with np.load(shipped, allow_pickle=False) as a, np.load(exported, allow_pickle=False) as b:
            assert sorted(a.files) == sorted(b.files)
            stale = [k for k in a.files if not np.array_equal(a[k], b[k])]
        assert not stale, f"{shipped.name} differs from {pt.name} in {stale[:3]}: re-export it"
    net = NumpyR2ET.load(shipped or exported)
    args = inputs(np.random.default_rng(7), 2, 20)
    diffs = max_diff(torch_forward(model, args), net.forward(*args))
    assert max(diffs.values()) < TOL, diffs
    motion, target = synthetic_motion(40, seed=5), synthetic_character()
    ref = R2ETMethod(model).retarget(motion, target)
    res = NumpyR2ETMethod(net).retarget(motion, target)
    assert np.abs(res.rotations - ref.rotations).max() < TOL


# ----------------------------------------------------------------------------- the method


def test_method_matches_torch_method(cpu_model):
    model, path = cpu_model
    net = NumpyR2ET.load(path)
    target, bare = synthetic_character(), synthetic_character(with_mesh=False)
    source = synthetic_character(seed=4, scale=1.0, arm=1.0)
    cases = [
        (synthetic_motion(30), target, {}),                                 # φ_A = the data mean
        (synthetic_motion(30, seed=1, source=source), target, {"strength": 0.5}),  # φ_A from the source
        (synthetic_motion(12, seed=2), bare, {}),                           # no mesh: φ = 0
        (synthetic_motion(12, seed=3), target, {"joint_modes": "fixed", "joint_weights": 1.0}),
        (synthetic_motion(12, seed=4), target, {"source_shape": np.full((J, 3), 0.2),
                                                "joint_weights": {"LeftArm": 0.5}}),
    ]
    for motion, character, kwargs in cases:
        ref = R2ETMethod(model, chunk_frames=8, **kwargs).retarget(motion, character)
        res = NumpyR2ETMethod(net, chunk_frames=7, **kwargs).retarget(motion, character)
        assert (res.method, res.fps) == (ref.method, ref.fps)
        assert np.abs(res.rotations - ref.rotations).max() < PUSH_TOL
        assert np.allclose(np.linalg.norm(res.rotations, axis=-1), 1.0, atol=1e-12)
        assert np.array_equal(res.root_positions, ref.root_positions)
        assert set(res.extra_rotations) == set(ref.extra_rotations) == {"LeftHandIndex1"}
        for key in ("q_sem", "q_shape", "w"):
            assert res.info[key].shape == ref.info[key].shape
            assert np.abs(res.info[key] - ref.info[key]).max() < (PUSH_TOL if key == "q_shape" else TOL), key
        for key in ("q_copy", "phi_A", "phi_B"):
            assert np.allclose(res.info[key], ref.info[key], atol=1e-12), key
        for key in ("root_scale", "strength", "joint_weights", "joint_modes"):
            assert res.info[key] is ref.info[key] or res.info[key] == ref.info[key], key
    assert np.allclose(res.info["phi_B"], shape_descriptor(target.vertices, target.weights))
    empty = Motion(name="empty", rotations=np.zeros((0, J, 4)), root_positions=np.zeros((0, 3)), fps=30.0,
                   offsets=tpose_offsets())
    assert NumpyR2ETMethod(net).retarget(empty, target).rotations.shape == (0, J, 4)


def test_register_numpy_methods(cpu_model):
    model, path = cpu_model
    motion, target = synthetic_motion(10), synthetic_character()
    saved = dict(methods._REGISTRY)
    try:
        assert methods.set_backend("numpy", path) == "numpy"
        got = {name: methods.get_method(name) for name in variants.R2ET_VARIANTS}
        assert all(isinstance(m, NumpyR2ETMethod) for m in got.values())
        assert got["r2et"].model is got["r2et_wo_w"].model  # loaded once
        assert got["r2et_wo_gw"].label == "R²ET w/o shape & gate"
        assert methods.resolve_method("auto")[0] == "r2et"
        wo_gw = got["r2et_wo_gw"].retarget(motion, target)
        assert wo_gw.method == "r2et_wo_gw"
        assert np.allclose(wo_gw.rotations, wo_gw.info["q_sem"], atol=1e-12)
        wo_w = got["r2et_wo_w"].retarget(motion, target)
        assert np.allclose(wo_w.rotations, wo_w.info["q_shape"], atol=1e-12)
        ref = R2ETMethod(model).retarget(motion, target)
        full = got["r2et"].retarget(motion, target)
        assert np.abs(full.rotations - ref.rotations).max() < TOL
        # the contact guard runs by default and reports a scale per frame and arm; the variant
        # without it keeps the networks' shape output (here untouched by the guard as well)
        assert got["r2et"].guard and not got["r2et_no_guard"].guard
        assert full.info["guard_scale"].shape == (motion.num_frames, 2)
        assert ((full.info["guard_scale"] >= 0) & (full.info["guard_scale"] <= 1)).all()
        unguarded = got["r2et_no_guard"].retarget(motion, target)
        assert unguarded.method == "r2et_no_guard" and unguarded.info["guard_scale"] is None
        if (full.info["guard_scale"] == 1.0).all():
            assert np.array_equal(unguarded.rotations, full.rotations)
        # the contact step is on by default; the variant without it keeps everything else
        assert got["r2et"].contact_step and not got["r2et_no_step"].contact_step and got["r2et_no_step"].guard
        assert got["r2et_no_step"].label == "R²ET w/o contact step"
        assert got["r2et_no_step"].retarget(motion, target).info["contact_step"] is None
    finally:
        methods._REGISTRY.clear()
        methods._REGISTRY.update(saved)


# ----------------------------------------------------------------------------- bad files


def _rewrite(src: Path, dst: Path, drop=(), **replace) -> Path:
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in drop}
    arrays.update(replace)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return dst


def test_bad_files_raise_one_line_errors(cpu_model, tmp_path):
    _, good = cpu_model
    cfg = json.loads(str(np.load(good)["__config__"]))
    name = "skeleton_module.decoder.2.weight"
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip at all" * 10)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    not_ours = tmp_path / "other.npz"
    np.savez(not_ours, a=np.zeros(3))
    pickled = _rewrite(good, tmp_path / "pickled.npz", __config__=np.array([cfg], dtype=object))
    cases = {
        tmp_path / "missing.npz": "not found",
        garbage: "not a readable",
        truncated: "not a readable",
        not_ours: "not an R²ET numpy weights file",
        pickled: "not a readable",
        _rewrite(good, tmp_path / "v2.npz", __format_version__=np.array(2)): "format version 2",
        _rewrite(good, tmp_path / "json.npz", __config__=np.array("{oops")): "unreadable config",
        _rewrite(good, tmp_path / "field.npz", __config__=np.array(json.dumps(
            {k: v for k, v in cfg.items() if k != "q_heads"}))): "q_heads is missing",
        _rewrite(good, tmp_path / "type.npz", __config__=np.array(json.dumps(
            {**cfg, "q_width": "wide"}))): "q_width",
        _rewrite(good, tmp_path / "residual.npz", __config__=np.array(json.dumps(
            {**cfg, "skeleton_residual": "sideways"}))): "skeleton_residual",
        _rewrite(good, tmp_path / "paper.npz", __config__=np.array(json.dumps(
            preset_config("paper").to_dict()))): "do not match its config",
        _rewrite(good, tmp_path / "drop.npz", drop=(name,)): f"missing: {name}",
        _rewrite(good, tmp_path / "extra.npz", **{"gate.net.99.weight": np.zeros(3, np.float32)}): "unexpected",
        _rewrite(good, tmp_path / "shape.npz", **{name: np.zeros((4, 3), np.float32)}): "wrong shape",
        _rewrite(good, tmp_path / "nonorm.npz", drop=("normalization.q_std",)): "normalization.q_std",
        _rewrite(good, tmp_path / "std.npz", **{"normalization.q_std": np.zeros((J, 4), np.float32)}): "positive",
        _rewrite(good, tmp_path / "nan.npz", **{name: np.full((4, 128), np.nan, np.float32)}): "non-finite",
    }
    for path, message in cases.items():
        with pytest.raises(R2ETError) as err:
            NumpyR2ET.load(path)
        text = str(err.value)
        assert message in text and "\n" not in text, (path.name, text)


# ----------------------------------------------------------------------------- no torch


def test_numpy_backend_never_imports_torch(cpu_model, tmp_path):
    """In a fresh interpreter where any import of torch fails (and is recorded), the backend
    loads, runs a forward pass and a registered method's retarget."""
    script = textwrap.dedent(f"""
        import importlib.abc, importlib.machinery, sys, traceback
        attempts = []

        class Blocked(importlib.abc.Loader):
            def create_module(self, spec):
                attempts.append("".join(traceback.format_stack(limit=12)))
                raise ImportError("torch is blocked in this test")

            def exec_module(self, module):  # pragma: no cover
                raise ImportError("torch is blocked in this test")

        class Guard(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    return importlib.machinery.ModuleSpec(name, Blocked())
                return None

        sys.meta_path.insert(0, Guard())
        sys.path.insert(0, {str(REPO)!r})
        sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
        import numpy as np
        import r2et_blender.r2et.numpy_networks as nm
        assert "torch" not in sys.modules
        net = nm.NumpyR2ET.load({str(cpu_model[1])!r})
        q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (1, 3, 22, 1))
        out = net.forward(q, np.ones((1, 22, 3)), np.ones((1, 22, 3)), np.zeros((1, 22, 3)), np.zeros((1, 22, 3)))
        from r2et_blender.core import methods
        methods.set_backend("numpy", {str(cpu_model[1])!r})
        from test_numpy_model_helpers import motion_and_character
        motion, character = motion_and_character()
        res = methods.get_method("r2et").retarget(motion, character)
        assert res.rotations.shape == (motion.num_frames, 22, 4)
        if attempts or "torch" in sys.modules:
            print("TORCH IMPORTED:\\n" + "\\n".join(attempts))
            sys.exit(1)
        print("ok", out["w"].shape)
    """)
    helpers = tmp_path / "helpers"
    helpers.mkdir()
    # A torch-free copy of this file's synthetic data helpers (this test module imports torch).
    (helpers / "test_numpy_model_helpers.py").write_text(textwrap.dedent("""
        import numpy as np
        from r2et_blender.core import skeleton as S
        from r2et_blender.core.types import Character, Motion

        def motion_and_character():
            J = S.NUM_JOINTS
            rng = np.random.default_rng(0)
            offsets = np.array([[0, 0.95, 0]] + [[0.05 * (j % 3 - 1), -0.1 if j in range(6, 14) else 0.1, 0]
                                                 for j in range(1, J)])
            q = rng.normal(size=(9, J, 4))
            q /= np.linalg.norm(q, axis=-1, keepdims=True)
            motion = Motion(name="m", rotations=q, root_positions=np.tile(offsets[0], (9, 1)), fps=30.0,
                            offsets=offsets)
            verts = rng.normal(size=(J * 10, 3)).astype(np.float32)
            weights = np.repeat(np.eye(J, dtype=np.float32), 10, axis=0)
            faces = np.arange(J * 10 - (J * 10) % 3, dtype=np.int32).reshape(-1, 3)
            return motion, Character(name="c", offsets=offsets * 1.1, present=np.ones(J, bool),
                                     vertices=verts, faces=faces, weights=weights)
    """))
    script = script.replace(repr(str(Path(__file__).resolve().parent)), repr(str(helpers)))
    env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}

    def run(code: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)

    proc = run(script)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().startswith("ok")
    # Control: the guard does catch an import of torch (here through the torch backend).
    control = run(script.replace("import r2et_blender.r2et.numpy_networks as nm",
                                 "import r2et_blender.r2et.model_io"))
    assert control.returncode != 0 and "blocked" in control.stderr, control.stdout + control.stderr


def test_files_without_the_residual_field_use_the_reference_de_standardisation(tmp_path):
    """Weights written before ``skeleton_residual`` existed were trained with the data-mean
    de-standardisation: loading them without the field must reproduce that forward pass."""
    cfg = preset_config("cpu")
    cfg.skeleton_residual = "data_mean"
    torch.manual_seed(4)
    model = R2ET(cfg, real_normalization(1)).eval()
    good = export_numpy(tmp_path / "m.npz", model)
    data = json.loads(str(np.load(good)["__config__"]))
    data.pop("skeleton_residual")
    old = _rewrite(good, tmp_path / "old.npz", __config__=np.array(json.dumps(data)))
    args = inputs(np.random.default_rng(6), 1, 3)
    net = NumpyR2ET.load(old)
    assert net.config["skeleton_residual"] == "data_mean"
    assert max(max_diff(torch_forward(model, args), net.forward(*args)).values()) < TOL


def perturbed_model(cfg, seed: int, normalization_seed: int) -> R2ET:
    """R2ET(cfg) with real statistics and every weight moved by N(0, 0.05) (eval mode)."""
    torch.manual_seed(seed)
    model = R2ET(cfg, real_normalization(normalization_seed))
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)
    return model.eval()


def test_identity_residual_matches_torch(tmp_path):
    cfg = preset_config("cpu")
    cfg.skeleton_residual = "identity"
    model = perturbed_model(cfg, 2, 1)
    net = NumpyR2ET.load(export_numpy(tmp_path / "identity.npz", model))
    assert net.config["skeleton_residual"] == "identity"
    args = inputs(np.random.default_rng(8), 2, 3)
    diffs = max_diff(torch_forward(model, args), net.forward(*args))
    assert max(diffs.values()) < TOL, diffs


def test_semantic_inputs_reach_both_backends_and_change_the_skeleton_output(tmp_path):
    cfg = preset_config("cpu")
    cfg.semantic_inputs = True
    model = perturbed_model(cfg, 4, 1)
    assert model.skeleton_module.q_encoder.embed.in_features == 10
    net = NumpyR2ET.load(export_numpy(tmp_path / "semantic.npz", model))
    assert net.config["semantic_inputs"] is True
    args = inputs(np.random.default_rng(9), 2, 3)
    out_t = torch_forward(model, args)
    diffs = max_diff(out_t, net.forward(*args))
    assert max(diffs.values()) < TOL, diffs
    # the inputs carry the target skeleton into the rotation tokens: zeroing their weights changes q^γ
    with torch.no_grad():
        model.skeleton_module.q_encoder.embed.weight[:, 4:] = 0.0
    assert float((torch_forward(model, args).q_sem - out_t.q_sem).abs().max()) > 1e-4


def contact_model(seed: int = 5) -> R2ET:
    cfg = preset_config("cpu")
    cfg.contact_features = True
    return perturbed_model(cfg, seed, 2)


def test_contact_features_reach_both_backends_and_change_the_shape_output(tmp_path):
    from r2et_blender.core import contact_features as CF

    model = contact_model()
    net = NumpyR2ET.load(export_numpy(tmp_path / "contact.npz", model))
    assert net.config["contact_features"] is True
    args = inputs(np.random.default_rng(9), 2, 4)
    feats = np.random.default_rng(10).uniform(-1, 1, size=(2, 4, CF.NUM_FEATURES)).astype(np.float32)
    seen = []

    def fn(q_sem):
        seen.append(np.asarray(q_sem).shape)
        return feats

    with torch.no_grad():
        ref = model(*(torch.as_tensor(x) for x in args), contact=lambda q: torch.as_tensor(fn(q)))
    out = net.forward(*args, contact=fn)
    assert seen == [(2, 4, J, 4), (2, 4, J, 4)]           # called with q^γ, once per backend
    assert max(max_diff(ref, out).values()) < TOL
    # without a callable: the "no geometry" features; they give another shape output and gate
    far = net.forward(*args)
    ref_far = torch_forward(model, args)
    assert max(max_diff(ref_far, far).values()) < TOL
    np.testing.assert_allclose(far["q_sem"], out["q_sem"])   # ΔF_s does not see the features
    assert np.abs(far["w"] - out["w"]).max() > 1e-3 and np.abs(far["dq_g"] - out["dq_g"]).max() > 1e-3
    with pytest.raises(ValueError, match="contact features must be"):
        net.forward(*args, contact=lambda q: feats[:, :2])


def test_contact_pull_inputs_reach_both_backends_and_change_the_shape_output(tmp_path):
    from r2et_blender.core import contact_features as CF
    from dataclasses import replace

    from r2et_blender.core import contact_pull as CP

    cfg = preset_config("cpu")
    cfg.contact_features = cfg.contact_pull = True
    model = perturbed_model(cfg, 8, 2)
    assert model.gate.net[0].in_features == J * 10 + CF.NUM_FEATURES + CP.NUM_INPUTS
    net = NumpyR2ET.load(export_numpy(tmp_path / "pull.npz", model))
    assert net.config["contact_pull"] is True
    args = inputs(np.random.default_rng(11), 2, 4)
    feats = np.random.default_rng(12).uniform(-1, 1, size=(2, 4, CF.NUM_FEATURES)).astype(np.float32)
    with torch.no_grad():
        ref = model(*(torch.as_tensor(x) for x in args), contact=lambda q: torch.as_tensor(feats))
    out = net.forward(*args, contact=lambda q: feats)
    assert max(max_diff(ref, out).values()) < TOL
    # the inputs depend on the pose: zeroing their weights in the first layers changes the output
    with torch.no_grad():
        for layer in [m[0] for m in model.shape_module.limbs.values()] + [model.gate.net[0]]:
            layer.weight[:, -CP.NUM_INPUTS:] = 0.0
        cut = model(*(torch.as_tensor(x) for x in args), contact=lambda q: torch.as_tensor(feats))
    assert float((cut.dq_g - ref.dq_g).abs().max()) > 1e-4 and float((cut.w - ref.w).abs().max()) > 1e-4
    with pytest.raises(R2ETError, match="contact_pull needs contact_features"):
        replace(cfg, contact_features=False)


def test_contact_methods_agree_with_and_without_a_performer_body(tmp_path):
    model = contact_model(7)
    net = NumpyR2ET.load(export_numpy(tmp_path / "contact.npz", model))
    target, bare = synthetic_character(), synthetic_character(with_mesh=False)
    source = synthetic_character(seed=4, scale=1.0, arm=1.0)
    results = {}
    for name, motion, character in (("src", synthetic_motion(20, seed=1, source=source), target),
                                    ("nosrc", synthetic_motion(20, seed=1), target),
                                    ("bare", synthetic_motion(9, seed=2), bare)):
        ref = R2ETMethod(model, chunk_frames=8).retarget(motion, character)
        res = NumpyR2ETMethod(net, chunk_frames=7).retarget(motion, character)
        assert np.abs(res.rotations - ref.rotations).max() < TOL, name
        results[name] = res
    # the performer's body changes the source features and so the result
    assert np.abs(results["src"].info["q_shape"] - results["nosrc"].info["q_shape"]).max() > 1e-4


def test_files_without_the_contact_field_have_no_contact_inputs(tmp_path):
    cfg = preset_config("cpu")
    cfg.contact_features = False
    torch.manual_seed(6)
    model = R2ET(cfg, real_normalization(1)).eval()
    good = export_numpy(tmp_path / "m.npz", model)
    data = json.loads(str(np.load(good)["__config__"]))
    data.pop("contact_features", None)
    old = _rewrite(good, tmp_path / "old.npz", __config__=np.array(json.dumps(data)))
    net = NumpyR2ET.load(old)
    assert net.config["contact_features"] is False
    args = inputs(np.random.default_rng(6), 1, 3)
    assert max(max_diff(torch_forward(model, args), net.forward(*args)).values()) < TOL
    data["contact_features"] = "yes"
    bad = _rewrite(good, tmp_path / "bad.npz", __config__=np.array(json.dumps(data)))
    with pytest.raises(R2ETError, match="contact_features"):
        NumpyR2ET.load(bad)


def test_prefetched_contact_inputs_match_and_pass_errors_on():
    from r2et_blender.r2et.inference import ContactInputs

    target, source = synthetic_character(), synthetic_character(seed=4, scale=1.0, arm=1.0)
    motion = synthetic_motion(12, seed=3, source=source)
    q_sem = motion.rotations[None, 2:9]
    plain = ContactInputs(motion, target, motion.rotations, source).chunk(2)(q_sem)
    early = ContactInputs(motion, target, motion.rotations, source)
    early.prefetch()
    np.testing.assert_array_equal(early.chunk(2)(q_sem), plain)
    broken = Character(name="broken", offsets=source.offsets, present=source.present, vertices=source.vertices,
                       faces=source.faces, weights=source.weights[:, :5])     # not (V, 22)
    bad = ContactInputs(synthetic_motion(12, seed=3, source=broken), target, motion.rotations, broken)
    bad.prefetch()
    with pytest.raises(ValueError, match="weights must have shape"):
        bad.chunk(0)(q_sem)
