"""Tests of the R²ET networks (r2et_blender.r2et: config, torch networks and model, methods) and
their files (r2et.model_io)."""
from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from r2et_blender.core import methods  # noqa: E402
from r2et_blender.core import quaternion as Q  # noqa: E402
from r2et_blender.core import skeleton as S  # noqa: E402
from r2et_blender.core.errors import R2ETError  # noqa: E402
from r2et_blender.core.blend import blend_numpy, reblend  # noqa: E402
from r2et_blender.r2et.config import PRESETS, SHAPE_JOINT_ORDER, R2ETConfig, preset_config  # noqa: E402
from r2et_blender.r2et.methods import R2ETMethod  # noqa: E402
from r2et_blender.r2et.torch_model import R2ET, blend  # noqa: E402
from r2et_blender.r2et.torch_networks import Normalization, count_parameters  # noqa: E402
from r2et_blender.r2et import torch_quaternion as TQ  # noqa: E402
from r2et_blender.training.discriminator import Discriminator, discriminator_features  # noqa: E402
from r2et_blender.r2et.model_io import export_numpy, load_model, save_model  # noqa: E402
from r2et_blender.core.types import Character, Motion  # noqa: E402

J = S.NUM_JOINTS
OTHER_JOINTS = [j for j in range(J) if j not in SHAPE_JOINT_ORDER]


# ----------------------------------------------------------------------------- helpers


def tpose_offsets(scale: float = 1.0, arm: float = 1.0) -> np.ndarray:
    """A plausible canonical T-pose skeleton (metres; entry 0 = standing hips position)."""
    o = np.zeros((J, 3))
    o[0] = (0, 0.95, 0)
    o[1:6] = [(0, 0.10, 0), (0, 0.12, 0), (0, 0.12, 0), (0, 0.14, 0), (0, 0.10, 0)]
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        ix = S.JOINT_INDEX
        o[ix[side + "UpLeg"]] = (sx * 0.09, -0.05, 0)
        o[ix[side + "Leg"]] = (0, -0.42, 0)
        o[ix[side + "Foot"]] = (0, -0.40, 0)
        o[ix[side + "ToeBase"]] = (0, -0.06, 0.12)
        o[ix[side + "Shoulder"]] = (sx * 0.05, 0.10, 0)
        o[ix[side + "Arm"]] = (sx * 0.12 * arm, 0, 0)
        o[ix[side + "ForeArm"]] = (sx * 0.27 * arm, 0, 0)
        o[ix[side + "Hand"]] = (sx * 0.25 * arm, 0, 0)
    return o * scale


def random_unit(rng, shape, spread: float = 0.4) -> np.ndarray:
    """Random unit quaternions near the identity (w > 0 mostly)."""
    q = rng.normal(size=shape + (4,)) * spread
    q[..., 0] += 1.0
    return Q.normalize(q)


def nontrivial_normalization(seed: int = 0) -> Normalization:
    rng = np.random.default_rng(seed)
    rot = random_unit(rng, (400, J), 0.3)
    offs = tpose_offsets()[None] * rng.uniform(0.8, 1.2, size=(30, 1, 1))
    offs[..., 0] += rng.normal(scale=0.01, size=offs[..., 0].shape)
    shapes = rng.uniform(0.0, 0.5, size=(30, J, 3))
    return Normalization.from_data(rot, offs, shapes)


def make_model(preset: str = "cpu", seed: int = 0, norm: Normalization | None = None) -> R2ET:
    torch.manual_seed(seed)
    return R2ET(preset_config(preset), norm if norm is not None else nontrivial_normalization(seed))


def perturb(model: R2ET, seed: int = 1, scale: float = 0.05) -> R2ET:
    """Move every weight (so the shape module no longer outputs the identity)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * scale)
    return model


def batch_inputs(b: int = 2, t: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    q = torch.tensor(random_unit(rng, (b, t, J)), dtype=torch.float32)
    ga = torch.tensor(tpose_offsets()[None] * rng.uniform(0.8, 1.2, size=(b, 1, 1)), dtype=torch.float32)
    gb = torch.tensor(tpose_offsets()[None] * rng.uniform(0.8, 1.2, size=(b, 1, 1)), dtype=torch.float32)
    pa = torch.tensor(rng.uniform(0, 0.5, size=(b, J, 3)), dtype=torch.float32)
    pb = torch.tensor(rng.uniform(0, 0.5, size=(b, J, 3)), dtype=torch.float32)
    return q, ga, gb, pa, pb


def identity_like(x: torch.Tensor) -> torch.Tensor:
    out = torch.zeros_like(x)
    out[..., 0] = 1
    return out


# ----------------------------------------------------------------------------- config and sizes


def test_parameter_counts():
    paper = R2ET(preset_config("paper"))
    counts = paper.parameter_counts()
    # Reference: "about 446k". Our reading gives exactly 445,892 (q encoder 292,672, skeleton
    # encoder 87,040, decoder 66,180), within 5 % of 446k.
    assert counts["skeleton_module"] == 445_892
    assert abs(counts["skeleton_module"] - 446_000) / 446_000 < 0.05
    assert counts["shape_module"] == 499_752
    assert counts["gate"] == 512_790
    cpu = R2ET(preset_config("cpu")).parameter_counts()
    # 153,924 + 6 × 64 for the semantic inputs in the rotation tokens' embedding
    assert cpu["skeleton_module"] == 154_308
    assert cpu["total"] == 511_362
    assert cpu["shape_module"] == 194_088 and cpu["gate"] == 162_966
    assert count_parameters(Discriminator()) == 27_569


def test_config_roundtrip_and_validation():
    for name in PRESETS:
        cfg = preset_config(name)
        d = cfg.to_dict()
        json.dumps(d)
        assert R2ETConfig.from_dict(d) == cfg
    with pytest.raises(R2ETError, match="unknown field"):
        R2ETConfig.from_dict({"q_widht": 3})
    with pytest.raises(R2ETError, match="wrong type"):
        R2ETConfig.from_dict({"q_width": "256"})
    with pytest.raises(R2ETError, match="must divide"):
        R2ETConfig(q_heads=3)
    with pytest.raises(R2ETError, match="Unknown R²ET preset"):
        preset_config("gpu")


# ----------------------------------------------------------------------------- forward


def test_forward_shapes_and_units():
    model = make_model().eval()
    q, ga, gb, pa, pb = batch_inputs(2, 5)
    with torch.no_grad():
        out = model(q, ga, gb, pa, pb)
    for name in ("q_copy", "q_sem", "q_shape", "q", "dq_s", "dq_g"):
        assert getattr(out, name).shape == (2, 5, J, 4), name
    assert out.w.shape == out.w_used.shape == (2, 5, J)
    assert out.ones_mask.shape == (2, 5) and not out.ones_mask.any()
    assert torch.all((out.w > 0) & (out.w < 1))
    for name in ("q_sem", "q_shape", "q", "dq_s", "dq_g"):
        assert torch.allclose(getattr(out, name).norm(dim=-1), torch.ones(2, 5, J), atol=1e-5), name
    assert torch.equal(out.q_copy, q)


def test_untrained_shape_module_is_identity():
    # Non-trivial statistics: the identity must hold after de-standardisation + normalisation.
    model = make_model(norm=nontrivial_normalization(3)).eval()
    q, ga, gb, pa, pb = batch_inputs(2, 4)
    with torch.no_grad():
        out = model(q, ga, gb, pa, pb)
    assert torch.allclose(out.dq_g, identity_like(out.dq_g), atol=1e-6)
    assert torch.allclose(out.q_shape, out.q_sem, atol=1e-6)
    assert torch.equal(out.q_shape[:, :, OTHER_JOINTS], out.q_sem[:, :, OTHER_JOINTS])
    # New statistics re-initialise the last layers for them.
    model.set_normalization(nontrivial_normalization(7))
    with torch.no_grad():
        out = model(q, ga, gb, pa, pb)
    assert torch.allclose(out.dq_g, identity_like(out.dq_g), atol=1e-6)


def test_untrained_identity_residual_skeleton_module_is_the_copy():
    """``skeleton_residual="identity"``: an untrained ΔF_s leaves every joint
    as the Copy, whatever the statistics; the reference's data-mean de-standardisation does not."""
    q, ga, gb, pa, pb = batch_inputs(2, 4)
    for residual, is_copy in (("identity", True), ("data_mean", False)):
        cfg = preset_config("cpu")
        cfg.skeleton_residual = residual
        torch.manual_seed(0)
        model = R2ET(cfg, nontrivial_normalization(3)).eval()
        with torch.no_grad():
            out = model(q, ga, gb, pa, pb)
        same = torch.allclose(abs_dot(out.q_sem, q), torch.ones(q.shape[:-1]), atol=1e-6)
        assert same == is_copy, residual
    assert preset_config("paper").skeleton_residual == "data_mean"
    with pytest.raises(R2ETError, match="skeleton_residual"):
        R2ETConfig(skeleton_residual="sideways")


def abs_dot(a, b):
    return (a * b).sum(-1).abs()


def test_semantic_result_is_detached_for_shape_and_gate():
    model = make_model().train()
    q, ga, gb, pa, pb = batch_inputs(2, 6)
    out = model(q, ga, gb, pa, pb)
    (out.q_shape.square().sum() + out.q.square().sum() + out.w.sum()).backward()
    assert all(p.grad is None for p in model.skeleton_module.parameters())
    shape_grads = [p.grad for p in model.shape_module.parameters() if p.grad is not None]
    assert shape_grads and any(g.abs().sum() > 0 for g in shape_grads)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.gate.parameters())
    # A loss on q^γ does reach ΔF_s.
    model.zero_grad()
    out = model(q, ga, gb, pa, pb)
    out.q_sem[..., 1:].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.skeleton_module.parameters())


def test_residuals_composed_on_the_right():
    model = make_model(norm=Normalization()).eval()  # mean 0, std 1: Δq = normalize(raw)
    model.config.skeleton_residual = "data_mean"    # (about the identity it would be raw + 1)
    rng = np.random.default_rng(5)
    b, t = 2, 3
    q, ga, gb, pa, pb = batch_inputs(b, t)
    dq_s = random_unit(rng, (b, t, J), 0.8)
    dq_g = random_unit(rng, (b, t, len(SHAPE_JOINT_ORDER)), 0.8)
    model.skeleton_module.forward = lambda *a: torch.tensor(dq_s, dtype=torch.float32)
    model.shape_module.forward = lambda x: torch.tensor(dq_g, dtype=torch.float32)
    with torch.no_grad():
        out = model(q, ga, gb, pa, pb)
    qa = q.double().numpy()
    right = Q.multiply(qa, dq_s)
    assert np.allclose(TQ.multiply(q.double(), torch.tensor(dq_s)).numpy(), right, atol=1e-12)
    left = Q.multiply(dq_s, qa)
    assert np.allclose(out.q_sem.numpy(), right, atol=1e-6)
    assert not np.allclose(out.q_sem.numpy(), left, atol=1e-3)
    sem = out.q_sem.double().numpy()
    idx = list(SHAPE_JOINT_ORDER)
    assert np.allclose(out.q_shape.numpy()[:, :, idx], Q.multiply(sem[:, :, idx], dq_g), atol=1e-6)
    assert not np.allclose(out.q_shape.numpy()[:, :, idx], Q.multiply(dq_g, sem[:, :, idx]), atol=1e-3)
    assert np.array_equal(out.q_shape.numpy()[:, :, OTHER_JOINTS], out.q_sem.numpy()[:, :, OTHER_JOINTS])
    assert np.allclose(out.dq_g.numpy()[:, :, OTHER_JOINTS], [1, 0, 0, 0])


def test_eval_is_deterministic_training_uses_ones_gate_on_40_percent():
    model = perturb(make_model())
    q, ga, gb, pa, pb = batch_inputs(8, 125)  # 1,000 frames
    model.eval()
    with torch.no_grad():
        a = model(q, ga, gb, pa, pb, strength=1.0)
        b = model(q, ga, gb, pa, pb, strength=1.0)
    assert torch.equal(a.q, b.q) and torch.equal(a.w, b.w) and not a.ones_mask.any()
    assert torch.equal(a.w_used, a.w)

    model.train()
    torch.manual_seed(123)
    with torch.no_grad():
        out = model(q, ga, gb, pa, pb)
    frac = out.ones_mask.float().mean().item()
    assert 0.35 < frac < 0.45, frac  # 1,000 Bernoulli(0.4) draws: σ ≈ 0.015
    m = out.ones_mask
    assert torch.all(out.w_used[m] == 1.0)
    assert torch.equal(out.w_used[~m], out.w[~m])
    assert not torch.all(out.w[m] == 1.0)
    # Those frames get the full shape result (k = 1 in training).
    aligned = torch.where((out.q_sem * out.q_shape).sum(-1, keepdim=True) < 0, -out.q_shape, out.q_shape)
    assert torch.allclose(out.q[m], aligned[m], atol=1e-6)
    torch.manual_seed(124)
    with torch.no_grad():
        other = model(q, ga, gb, pa, pb)
    assert not torch.equal(other.ones_mask, out.ones_mask)


def test_batching_over_frames_equals_per_frame_evaluation():
    model = perturb(make_model()).eval()
    q, ga, gb, pa, pb = batch_inputs(2, 4)
    with torch.no_grad():
        full = model(q, ga, gb, pa, pb)
        for bi in range(2):
            for ti in range(4):
                one = model(q[bi:bi + 1, ti:ti + 1], ga[bi:bi + 1], gb[bi:bi + 1], pa[bi:bi + 1], pb[bi:bi + 1])
                for name in ("q_sem", "q_shape", "q", "w"):
                    assert torch.allclose(getattr(one, name)[0, 0], getattr(full, name)[bi, ti], atol=1e-5), name


def test_factored_decoder_equals_literal_concatenation():
    model = perturb(make_model("paper")).eval()
    q, ga, gb, pa, pb = batch_inputs(2, 3)
    sk, norm = model.skeleton_module, model.normalization
    args = (norm.standardize_q(q), norm.standardize_offsets(ga), norm.standardize_offsets(gb))
    with torch.no_grad():
        assert torch.allclose(sk(*args), sk.forward_reference(*args), atol=1e-4, rtol=1e-5)


# ----------------------------------------------------------------------------- blend


def _blend_case(seed=0):
    rng = np.random.default_rng(seed)
    a = random_unit(rng, (7, J), 0.6)
    b = random_unit(rng, (7, J), 0.6)
    b[::2] *= -1  # half of them in the other hemisphere
    w = rng.uniform(0, 1, size=(7, J))
    return a, b, w


def test_blend_limits_units_and_hemisphere():
    a, b, w = _blend_case()
    assert np.allclose(blend_numpy(a, b, w, strength=0.0), a, atol=1e-12)
    aligned = np.where(np.sum(a * b, -1, keepdims=True) < 0, -b, b)
    ones = np.ones_like(w)
    assert np.allclose(blend_numpy(a, b, ones, strength=1.0), aligned, atol=1e-12)
    out = blend_numpy(a, b, w, strength=0.8)
    assert np.allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    # The same as the core nlerp (which also aligns hemispheres) with t = k·w.
    assert np.allclose(out, Q.nlerp(a, b, 0.8 * w[..., None]), atol=1e-12)
    # q and -q as the shape result give the same blend.
    assert np.allclose(blend_numpy(a, -b, w), blend_numpy(a, b, w), atol=1e-12)
    # A rotation blended with its own negation stays itself at any t.
    assert np.allclose(blend_numpy(a, -a, w, strength=1.0), a, atol=1e-12)


def test_blend_fixed_and_learned_modes():
    a, b, w = _blend_case(1)
    modes = {"LeftArm": "fixed", "RightForeArm": "fixed"}
    weights = {"LeftArm": 0.3, "RightForeArm": 1.0, "LeftLeg": 0.5}
    out = blend_numpy(a, b, w, strength=0.6, joint_weights=weights, joint_modes=modes)
    la, rf, ll = S.JOINT_INDEX["LeftArm"], S.JOINT_INDEX["RightForeArm"], S.JOINT_INDEX["LeftLeg"]
    assert np.allclose(out[:, la], Q.nlerp(a[:, la], b[:, la], 0.3), atol=1e-12)  # fixed, ignores k and w
    assert np.allclose(out[:, rf], Q.nlerp(a[:, rf], b[:, rf], 1.0), atol=1e-12)
    assert np.allclose(out[:, ll], Q.nlerp(a[:, ll], b[:, ll], (0.6 * 0.5 * w[:, ll])[:, None]), atol=1e-12)
    hips = S.JOINT_INDEX["Hips"]
    assert np.allclose(out[:, hips], Q.nlerp(a[:, hips], b[:, hips], (0.6 * w[:, hips])[:, None]), atol=1e-12)
    # All joints fixed at 1: the w/oW ablation gives q^{γ+φ}.
    assert np.allclose(blend_numpy(a, b, w, joint_modes="fixed"), Q.nlerp(a, b, 1.0), atol=1e-12)
    with pytest.raises(R2ETError, match="blend mode"):
        blend_numpy(a, b, w, joint_modes={"Hips": "auto"})
    with pytest.raises(R2ETError, match="unknown joint"):
        blend_numpy(a, b, w, joint_weights={"Tail": 1.0})


def test_numpy_and_torch_blend_agree():
    a, b, w = _blend_case(2)
    kw = dict(strength=0.7, joint_weights={"LeftArm": 0.4, "Head": 2.0}, joint_modes={"LeftArm": "fixed"})
    ref = blend_numpy(a, b, w, **kw)
    t = blend(torch.tensor(a, dtype=torch.float32), torch.tensor(b, dtype=torch.float32),
              torch.tensor(w, dtype=torch.float32), **kw)
    assert np.allclose(t.numpy(), ref, atol=1e-6)
    assert np.allclose(blend(a, b, w, **kw), ref)  # numpy input → numpy path


# ----------------------------------------------------------------------------- discriminator


def test_discriminator_shapes():
    disc = Discriminator(preset_config("cpu")).eval()
    x = torch.randn(4, 60, 3)
    with torch.no_grad():
        y = disc(x)
        assert disc.logits(x).shape == (4, 1)
        assert disc(torch.randn(4, 120, 3)).shape == (4, 3)
    assert y.shape == (4, 1) and torch.all((y > 0) & (y < 1))
    assert R2ETConfig().disc_output_length(60) == 1
    assert R2ETConfig().disc_output_length(31) == 0
    with pytest.raises(ValueError, match="too short"):
        disc(torch.randn(2, 20, 3))
    feats = discriminator_features(torch.randn(4, 60, J, 3), torch.tensor([1.0, 1.5, 2.0, 1.7]))
    assert feats.shape == (4, 60, 3)


# ----------------------------------------------------------------------------- files


def test_save_load_roundtrip_and_numpy_export(tmp_path):
    model = perturb(make_model()).eval()
    q, ga, gb, pa, pb = batch_inputs(2, 5)
    meta = {"training_data": "synthetic", "licence": "CC BY-NC 4.0", "epochs": [30, 50]}
    path = save_model(tmp_path / "m.pt", model, model.config, model.normalization, meta)
    loaded, config, meta2 = load_model(path)
    assert config == model.config and meta2 == meta and not loaded.training
    with torch.no_grad():
        a, b = model(q, ga, gb, pa, pb), loaded(q, ga, gb, pa, pb)
    for name in ("q_sem", "q_shape", "q", "w"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    for k in Normalization.KEYS:
        assert torch.equal(getattr(loaded.normalization, k), getattr(model.normalization, k))
    # Only tensors and primitive types inside.
    torch.load(path, weights_only=True)

    npz = export_numpy(tmp_path / "m.npz", model, model.normalization, model.config)
    with np.load(npz, allow_pickle=False) as data:
        names = set(data.files)
        state = {k: v for k, v in model.state_dict().items()}
        assert set(state) <= names
        for k, v in state.items():
            assert data[k].dtype == np.float32 and np.array_equal(data[k], v.numpy()), k
        assert R2ETConfig.from_dict(json.loads(str(data["__config__"]))) == model.config


def test_bad_model_files_raise_clear_errors(tmp_path):
    model = make_model()
    good = save_model(tmp_path / "good.pt", model, meta={})

    with pytest.raises(R2ETError, match="not found"):
        load_model(tmp_path / "missing.pt")

    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(2000))
    with pytest.raises(R2ETError, match="not a readable R²ET model file") as err:
        load_model(junk)
    assert "\n" not in str(err.value)

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(R2ETError, match="corrupt or truncated"):
        load_model(truncated)

    payload = torch.load(good, weights_only=True)
    wrong_version = dict(payload, format_version=99)
    torch.save(wrong_version, tmp_path / "v99.pt")
    with pytest.raises(R2ETError, match="format version 99.*reads version 1"):
        load_model(tmp_path / "v99.pt")

    torch.save({"hello": 1}, tmp_path / "other.pt")
    with pytest.raises(R2ETError, match="not an R²ET model file"):
        load_model(tmp_path / "other.pt")

    mismatched = dict(payload, config=preset_config("paper").to_dict())  # cpu weights, paper config
    torch.save(mismatched, tmp_path / "mismatch.pt")
    with pytest.raises(R2ETError, match="weights do not match its config") as err:
        load_model(tmp_path / "mismatch.pt")
    assert "\n" not in str(err.value)

    bad_config = dict(payload, config=dict(payload["config"], q_widht=3))
    torch.save(bad_config, tmp_path / "badcfg.pt")
    with pytest.raises(R2ETError, match="invalid config"):
        load_model(tmp_path / "badcfg.pt")

    with pytest.raises(R2ETError, match="differs"):
        save_model(tmp_path / "x.pt", model, preset_config("paper"))


# ----------------------------------------------------------------------------- the method


def _local_shape_descriptor(vertices, weights):
    """φ per reference §1 (AABB extents of dominant-joint vertices / whole-mesh extents)."""
    v = np.asarray(vertices, dtype=np.float64)
    dom = np.argmax(weights, axis=1)
    total = v.max(0) - v.min(0)
    phi = np.zeros((J, 3))
    for j in range(J):
        sel = v[dom == j]
        if len(sel):
            phi[j] = (sel.max(0) - sel.min(0)) / np.where(total > 0, total, 1.0)
    return phi


@pytest.fixture
def body_module(monkeypatch):
    """core.body if present, else a stand-in with the reference shape descriptor."""
    try:
        from r2et_blender.core import body
    except ImportError:
        body = types.ModuleType("r2et_blender.core.body")
        body.shape_descriptor = _local_shape_descriptor
        monkeypatch.setitem(sys.modules, "r2et_blender.core.body", body)
    return body


def synthetic_motion(t: int = 40, seed: int = 0) -> Motion:
    rng = np.random.default_rng(seed)
    offsets = tpose_offsets(1.0)
    root = offsets[0] + np.stack([np.zeros(t), 0.02 * np.sin(np.arange(t) / 5), 0.03 * np.arange(t)], axis=1)
    return Motion(name="synthetic", rotations=random_unit(rng, (t, J), 0.3), root_positions=root, fps=30.0,
                  offsets=offsets, extra_rotations={"LeftHandIndex1": random_unit(rng, (t,), 0.2)})


def synthetic_character(with_mesh: bool = True, seed: int = 0) -> Character:
    from test_numpy_model import synthetic_character as blob  # the one synthetic body of the model tests

    return blob(with_mesh, seed)


def test_method_retarget(body_module):
    model = perturb(make_model(), scale=0.02)
    method = R2ETMethod(model, chunk_frames=16)  # several chunks
    motion, character = synthetic_motion(40), synthetic_character()
    result = method.retarget(motion, character)
    assert result.method == "r2et" and result.fps == motion.fps
    assert result.rotations.shape == (40, J, 4)
    assert np.allclose(np.linalg.norm(result.rotations, axis=-1), 1.0, atol=1e-9)
    scale = character.height / motion.height
    assert result.info["root_scale"] == pytest.approx(scale)
    assert np.allclose(result.root_positions,
                       character.offsets[0] + scale * (motion.root_positions - motion.offsets[0]))
    assert set(result.extra_rotations) == {"LeftHandIndex1"}
    info = result.info
    assert info["q_sem"].shape == info["q_shape"].shape == info["q_copy"].shape == (40, J, 4)
    assert info["w"].shape == (40, J)
    assert np.allclose(info["phi_B"], body_module.shape_descriptor(character.vertices, character.weights))
    assert np.allclose(info["phi_A"], model.normalization.phi_mean.numpy())
    # Deterministic, chunking-independent, and the same as one batched forward pass.
    again = R2ETMethod(model, chunk_frames=4096).retarget(motion, character)
    assert np.allclose(again.rotations, result.rotations, atol=1e-6)
    # Re-blending uses the cache only.
    assert np.allclose(reblend(result), result.rotations, atol=1e-12)
    assert np.allclose(reblend(result, strength=0.0), info["q_sem"], atol=1e-12)
    assert not np.allclose(reblend(result, strength=1.0), result.rotations, atol=1e-6)
    # The model's mode is left as it was.
    assert model.training


def test_method_without_mesh_and_registration(tmp_path, body_module):
    model = perturb(make_model(), scale=0.02).eval()
    motion, bare = synthetic_motion(12), synthetic_character(with_mesh=False)
    result = R2ETMethod(model, strength=0.5).retarget(motion, bare)
    assert np.array_equal(result.info["phi_A"], np.zeros((J, 3)))
    assert np.array_equal(result.info["phi_B"], np.zeros((J, 3)))
    assert np.allclose(np.linalg.norm(result.rotations, axis=-1), 1.0, atol=1e-9)
    assert result.info["strength"] == 0.5

    path = save_model(tmp_path / "r2et.pt", model, meta={"licence": "test"})
    saved = dict(methods._REGISTRY)
    try:
        assert methods.set_backend("torch", path) == "torch"
        method = methods.get_method("r2et")
        assert method.label == "R²ET" and method.meta == {"licence": "test"}
        assert methods.resolve_method("auto")[0] == "r2et"
        again = method.retarget(motion, bare)
        assert np.allclose(again.info["q_sem"], result.info["q_sem"], atol=1e-6)
    finally:
        methods._REGISTRY.clear()
        methods._REGISTRY.update(saved)


def test_method_is_equivariant_to_the_world_yaw(body_module):
    """The networks see the root relative to the facing frame (as in training): turning the whole
    motion about the vertical turns the result the same way and changes nothing else."""
    from r2et_blender.core import quaternion as Q
    from r2et_blender.core.root_motion import yaw_quaternion

    model = perturb(make_model(), scale=0.02)
    motion = synthetic_motion()
    character = synthetic_character()
    turn = yaw_quaternion(np.array(1.3))
    turned = Motion(name="turned", rotations=motion.rotations.copy(), root_positions=motion.root_positions.copy(),
                    fps=motion.fps, offsets=motion.offsets)
    turned.rotations[:, 0] = Q.multiply(turn, motion.rotations[:, 0])
    a = R2ETMethod(model).retarget(motion, character).rotations
    b = R2ETMethod(model).retarget(turned, character).rotations
    assert np.degrees(Q.angle_between(b[:, 1:], a[:, 1:])).max() < 1e-3
    assert np.degrees(Q.angle_between(b[:, 0], Q.multiply(turn, a[:, 0]))).max() < 1e-3
