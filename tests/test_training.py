"""Tests of r2et_blender.training: losses, gradient routing, the stages, checkpoints and resume,
and the produced model file. Synthetic data only (ellipsoid characters, random smooth motions),
tiny networks, CPU, one thread."""
from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from r2et_blender.core import kinematics, root_motion, skeleton  # noqa: E402
from r2et_blender.core import quaternion as Q  # noqa: E402
from r2et_blender.r2et.methods import R2ETMethod  # noqa: E402
from r2et_blender.r2et.torch_model import R2ET  # noqa: E402
from r2et_blender.training import losses as L  # noqa: E402
from r2et_blender.training import synthetic  # noqa: E402
from r2et_blender.core.skeleton import LIMB_NAMES  # noqa: E402
from r2et_blender.training.config import StageConfig, TrainConfig, train_preset  # noqa: E402
from r2et_blender.training.data import Batch, BatchSampler, TrainCharacter  # noqa: E402
from r2et_blender.training.trainer import Trainer, compute_normalization  # noqa: E402

from training_helpers import (FakeOut, J, TINY_MODEL, WINDOW, axis_angle, characters, identity,  # noqa: E402,F401
                              manual_batch, motions, tiny_config, train_chars)


# ============================================================================ config and data


def test_config_presets_roundtrip_and_override():
    for name in ("paper", "cpu"):
        cfg = train_preset(name)
        cfg.validate()
        again = TrainConfig.from_dict(cfg.to_dict())
        assert again.to_dict() == cfg.to_dict()
    paper = train_preset("paper")
    assert (paper.stage1.epochs, paper.stage1.batch_size, paper.stage1.lr_decay_epoch) == (30, 32, 20)
    assert (paper.stage2.epochs, paper.stage2.batch_size, paper.stage2.lr_decay_epoch) == (50, 16, 30)
    assert paper.dead_zones == (3.0, 6.0, 10.0, 15.0) and paper.betas == (0.5, 0.999) and paper.grad_clip == 25
    w = paper.weights
    assert (w.adv, w.rec, w.rot, w.sem, w.cons, w.reg, w.gate_shape) == (2, 1, 10, 100, 1, 0.005, 0.5)
    cfg = train_preset("cpu").override(["stage1.epochs=3", "model.q_width=64", "seed=5"])
    assert cfg.stage1.epochs == 3 and cfg.model["q_width"] == 64 and cfg.seed == 5
    with pytest.raises(Exception):
        train_preset("cpu").override(["stage1.nope=1"])


def test_sampler_pairing_scaling_and_determinism(motions, train_chars):
    sampler = BatchSampler(motions, train_chars, 0.5, 8)
    b1 = sampler.batch(np.random.default_rng(3), np.arange(200) % motions.num_windows)
    b2 = sampler.batch(np.random.default_rng(3), np.arange(200) % motions.num_windows)
    assert torch.equal(b1.q_A, b2.q_A) and np.array_equal(b1.char_B, b2.char_B)
    assert 0.35 < float(b1.same.float().mean()) < 0.65
    assert np.all((b1.char_A == b1.char_B) == b1.same.numpy())
    # the motion is played on A as a copy; root velocity scales with height
    start = motions.windows[b1.window_index[0]]
    assert torch.equal(b1.q_A[0], torch.as_tensor(motions.rotations[start:start + WINDOW]))
    assert np.all(np.diff(b1.char_B) >= 0)  # grouped by target
    ratio = b1.vel_B[..., :3] / b1.vel_A[..., :3].where(b1.vel_A[..., :3].abs() > 1e-6, torch.ones(()))
    expect = (b1.height_B / b1.height_A)[:, None, None].expand_as(ratio)
    ok = b1.vel_A[..., :3].abs() > 1e-6
    assert torch.allclose(ratio[ok], expect[ok], rtol=1e-4)
    assert torch.equal(b1.vel_A[..., 3], b1.vel_B[..., 3])
    perf = motions.performer_heights[motions.clip_of_window[b1.window_index[0]]]
    assert torch.allclose(b1.vel_A[0, :, :3], torch.as_tensor(motions.velocity[start:start + WINDOW, :3])
                          * b1.height_A[0] / perf, rtol=1e-5)
    assert all(len(v) <= 8 for s in b1.samples.values() for v in s.values())


def test_normalization_from_training_data(motions, train_chars):
    norm = compute_normalization(motions, train_chars)
    q = motions.rotations.astype(np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    assert np.allclose(norm.q_mean.numpy(), q.mean(0), atol=1e-5)
    std = q.std(0)
    assert np.allclose(norm.q_std.numpy(), np.where(std < 1e-3, 1.0, std), atol=1e-5)
    offs = np.stack([c.offsets.numpy() for c in train_chars])
    assert np.allclose(norm.offset_mean.numpy(), offs.mean(0), atol=1e-6)
    assert np.allclose(norm.phi_mean.numpy(), np.stack([c.phi.numpy() for c in train_chars]).mean(0), atol=1e-6)


# ============================================================================ losses


def random_pose(b=2, t=5, seed=0, spread=0.5):
    g = torch.Generator().manual_seed(seed)
    aa = spread * torch.randn(b, t, 22, 3, generator=g)
    angle = aa.norm(dim=-1, keepdim=True)
    axis = aa / angle.clamp_min(1e-9)
    return torch.cat((torch.cos(angle / 2), axis * torch.sin(angle / 2)), dim=-1)


def test_semantic_loss_zero_for_identical_poses_and_uniform_scale(train_chars):
    q = random_pose()
    g = torch.stack([train_chars[0].offsets] * 2)
    assert float(L.semantic_loss(q, g, q, g)) < 1e-12
    assert float(L.semantic_loss(q, 1.3 * g, q, g)) < 1e-10  # height cancels under the row normalisation
    q2 = random_pose(seed=1).requires_grad_(True)
    loss = L.semantic_loss(q2, g, q, g)
    assert float(loss.detach()) > 1e-5
    loss.backward()
    assert q2.grad is not None and torch.isfinite(q2.grad).all() and q2.grad.abs().sum() > 0


def test_reconstruction_loss_zero_for_identity_retarget(train_chars):
    q = random_pose()
    batch = manual_batch(train_chars, q, [0, 1], [0, 1])
    assert float(L.reconstruction_loss(q, batch)) < 1e-12
    assert float(L.reconstruction_loss(-q, batch)) < 1e-12  # sign-aligned quaternions
    other = random_pose(seed=4).requires_grad_(True)
    loss = L.reconstruction_loss(other, batch)
    assert float(loss.detach()) > 0
    loss.backward()
    assert other.grad.abs().sum() > 0
    cross = manual_batch(train_chars, q, [0, 1], [1, 0])  # no same-character pair: no L_rec
    assert float(L.reconstruction_loss(other, cross).detach()) == 0.0
    # position error counts twice on the weighted joints
    w = L.position_weights()
    assert w[J["LeftLeg"]] == 2 and w[J["RightForeArm"]] == 2 and w[J["Head"]] == 1 and float(w.sum()) == 30


def test_twist_loss():
    q = identity((1, 1, 22))
    for j, axis in ((J["LeftForeArm"], [1, 0, 0]), (J["Spine"], [0, 1, 0]), (J["RightLeg"], [0, -1, 0])):
        qa = q.clone()
        qa[0, 0, j] = axis_angle(axis, math.radians(90))
        assert float(L.twist_loss(qa)) == 0.0  # under the 100° limit
        qa[0, 0, j] = axis_angle(axis, math.radians(130))
        ang = L.twist_angles(qa)[0, 0, j]
        assert abs(float(ang) - math.radians(130)) < 1e-5
        assert abs(float(L.twist_loss(qa)) - math.radians(30) ** 2 / 21) < 1e-6
        # a swing (rotation perpendicular to the bone) is no twist
        perp = [0, 0, 1]
        qa[0, 0, j] = axis_angle(perp, math.radians(150))
        assert float(L.twist_angles(qa)[0, 0, j]) < 1e-5 and float(L.twist_loss(qa)) == 0.0
    root = q.clone()
    root[0, 0, 0] = axis_angle([0, 1, 0], math.radians(170))
    assert float(L.twist_loss(root)) == 0.0  # the root is excluded
    x = q.clone()
    x[0, 0, J["LeftArm"]] = axis_angle([1, 0, 0], math.radians(140))
    x.requires_grad_(True)
    L.twist_loss(x).backward()
    assert x.grad[0, 0, J["LeftArm"]].abs().sum() > 0 and torch.isfinite(x.grad).all()


def test_world_positions_match_numpy_root_motion(motions):
    start = int(motions.windows[1])
    q = motions.rotations[start:start + WINDOW].astype(np.float64)
    v = motions.velocity[start:start + WINDOW].astype(np.float64).copy()
    v[:, 3] = 0.05  # noticeable turning
    offs = motions.offsets[motions.clip_of_window[1]].astype(np.float64)
    fm = root_motion.FacingMotion(q, v, np.array([0.0, offs[0, 1], 0.0]), 0.0)
    rot, root = root_motion.from_facing(fm)
    expect = kinematics.forward_kinematics(rot, offs, root_position=root)[1]
    got = L.world_positions(torch.as_tensor(q, dtype=torch.float64)[None], torch.as_tensor(offs)[None],
                            torch.as_tensor(v)[None])[0]
    assert np.allclose(got.numpy(), expect, atol=1e-9)
    feat = L.motion_features(torch.as_tensor(q)[None], torch.as_tensor(offs)[None], torch.as_tensor(v)[None],
                             torch.tensor([2.0], dtype=torch.float64))
    assert np.allclose(feat[0].numpy(), expect.mean(1) / 2.0, atol=1e-9)


def test_adversarial_losses():
    from r2et_blender.training.discriminator import Discriminator

    torch.manual_seed(0)
    d = Discriminator(TrainConfig(window=WINDOW, model=dict(TINY_MODEL)).model_config())
    real = torch.randn(3, WINDOW, 3)
    fake = torch.randn(3, WINDOW, 3, requires_grad=True)
    g = L.generator_loss(d, fake)
    g.backward()
    assert fake.grad.abs().sum() > 0
    loss, rs, fs = L.discriminator_loss(d, real, fake)
    assert loss.requires_grad and rs.shape == fs.shape and (0 <= fs).all() and (fs <= 1).all()


def reach(tpose, side: int, target) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations of (Arm, ForeArm) that put the hand joint on ``target`` with the elbow out
    to the side and down (two-bone placement by construction)."""
    arm, fore, hand = (15, 16, 17) if side > 0 else (19, 20, 21)
    s, e0, h0 = tpose[arm], tpose[fore], tpose[hand]
    l1, l2 = np.linalg.norm(e0 - s), np.linalg.norm(h0 - e0)
    target = np.asarray(target, dtype=np.float64)
    # elbow: on the circle of points at l1 from s and l2 from target, the one most to the side/down
    best, best_score = None, -np.inf
    for a in np.linspace(0, 2 * np.pi, 720, endpoint=False):
        for b in np.linspace(-1, 1, 81):
            d = np.array([np.cos(a) * np.sqrt(1 - b * b), b, np.sin(a) * np.sqrt(1 - b * b)])
            e = s + l1 * d
            err = abs(np.linalg.norm(target - e) - l2)
            score = -1e3 * err + side * e[0] - e[1]
            if score > best_score:
                best, best_score = e, score
    rest = np.array([float(side), 0.0, 0.0])
    r_arm = Q.between_vectors(rest, best - s)
    r_fore = Q.between_vectors(rest, target - best)
    q_fore = Q.multiply(Q.inverse(r_arm), r_fore)
    return torch.as_tensor(r_arm, dtype=torch.float32), torch.as_tensor(q_fore, dtype=torch.float32)


def pushed_pose(tpose=None, t=4):
    """First half of the frames: every limb pushed through the torso (arms turned inwards, legs
    turned up); second half: both hands laid on the front of the belly (contact)."""
    tpose = kinematics.rest_positions(synthetic.synthetic_offsets()) if tpose is None else tpose
    q = identity((1, t, 22))
    h = t // 2
    q[0, :h, J["LeftArm"]] = axis_angle([0, 1, 0], math.pi)
    q[0, :h, J["RightArm"]] = axis_angle([0, 1, 0], math.pi)
    q[0, :h, J["LeftUpLeg"]] = axis_angle([0, 0, 1], math.pi)
    q[0, :h, J["RightUpLeg"]] = axis_angle([1, 0, 0], math.pi)
    belly = tpose[2] + [0.0, 0.0, 0.07]
    for side, (arm, fore) in ((1, (15, 16)), (-1, (19, 20))):
        qa, qf = reach(tpose, side, belly + [0.08 * side, 0.0, 0.0])
        q[0, h:, arm], q[0, h:, fore] = qa, qf
    noise = random_pose(1, t, seed=7, spread=0.01)
    return Q_mul(q, noise)


def Q_mul(a, b):
    from r2et_blender.r2et import torch_quaternion as TQ

    return TQ.multiply(a, b)


def test_repulsive_zero_in_tpose_positive_when_pushed(train_chars):
    tpose = identity((1, 3, 22))
    batch = manual_batch(train_chars, tpose, [0], [0])
    terms = L.shape_terms(FakeOut(tpose), batch, train_chars, dead_zones=(0, 0, 0, 0), route=False)
    assert all(float(terms[f"R_{limb}"]) == 0.0 for limb in LIMB_NAMES)
    q = pushed_pose().requires_grad_(True)
    batch = manual_batch(train_chars, q.detach(), [0], [0])
    terms = L.shape_terms(FakeOut(q), batch, train_chars, dead_zones=(0, 0, 0, 0), route=False)
    for limb in LIMB_NAMES:
        assert float(terms[f"R_{limb}"].detach()) > 0, limb
    sum(terms[f"R_{limb}"] for limb in LIMB_NAMES).backward()
    for j in (J["LeftArm"], J["RightArm"], J["LeftUpLeg"], J["RightUpLeg"]):
        assert q.grad[0, 0, j].abs().sum() > 0
    # dead zones act per frame: frames 0-1 penetrate (R = their mean / 4 frames), 2-3 do not
    value = float(terms["R_left_arm"].detach()) * 4 / 2  # mean of the two penetrating frames
    half = L.shape_terms(FakeOut(q.detach()), batch, train_chars, dead_zones=(0.5 * value, 1e6, 1e6, 1e6),
                         route=False)
    assert float(half["R_left_arm"]) > 0 and float(half["R_right_arm"]) == 0.0
    big = L.shape_terms(FakeOut(q.detach()), batch, train_chars, dead_zones=(1e6,) * 4, route=False)
    assert all(float(big[f"R_{limb}"]) == 0.0 for limb in LIMB_NAMES)


def test_contact_and_attractive(train_chars):
    q = pushed_pose()
    batch = manual_batch(train_chars, q, [0], [0])
    contact = L.contact_masks(batch, train_chars, threshold=0.02)
    # arms through the body: hands are far out on the other side; arms down: hands beside the hips
    tpose_batch = manual_batch(train_chars, identity((1, 2, 22)), [0], [0])
    assert not any(bool(m.any()) for m in L.contact_masks(tpose_batch, train_chars).values())
    for name in ("left_hand", "right_hand"):
        assert contact[name][0].tolist() == [False, False, True, True], name
    none = {k: torch.zeros_like(v) for k, v in contact.items()}
    qq = q.clone().requires_grad_(True)
    t0 = L.shape_terms(FakeOut(qq), batch, train_chars, contact=none, route=False)
    assert float(t0["attract"].detach()) == 0.0
    wide = manual_batch(train_chars, q, [0], [1])  # the hands of a broader B: some in, some near
    t1 = L.shape_terms(FakeOut(qq), wide, train_chars, contact=contact, route=False)
    assert float(t1["attract"].detach()) > 0
    t1["attract"].backward()
    assert qq.grad[0, 2, J["LeftArm"]].abs().sum() > 0


# ============================================================================ gradient routing


def perturbed_model(seed=0) -> R2ET:
    """A tiny model whose residuals are small rotations (statistics centred on the identity) with
    random shape MLPs and gate."""
    from r2et_blender.r2et.torch_networks import Normalization

    torch.manual_seed(seed)
    norm = Normalization(q_mean=np.tile([1.0, 0, 0, 0], (22, 1)), q_std=np.full((22, 4), 0.1))
    model = R2ET(TrainConfig(model=dict(TINY_MODEL), window=WINDOW).model_config(), norm)
    with torch.no_grad():
        for p in list(model.shape_module.parameters()) + list(model.gate.parameters()):
            p.add_(0.1 * torch.randn_like(p))
    return model.eval()


def grads(loss, params):
    g = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    return torch.cat([(torch.zeros_like(p) if x is None else x).reshape(-1) for x, p in zip(g, params)])


def test_gradient_routing(train_chars):
    model = perturbed_model()
    q = torch.cat([pushed_pose(), pushed_pose()], dim=0)
    batch = manual_batch(train_chars, q, [2, 0], [2, 2])  # target: the crotch-bleeding character
    out = model(batch.q_A, batch.gamma_A, batch.gamma_B, batch.phi_A, batch.phi_B)
    contact = {k: torch.ones(2, q.shape[1], dtype=torch.bool) for k in ("left_hand", "right_hand")}
    kw = dict(dead_zones=(0, 0, 0, 0), contact=contact)
    routed = L.shape_terms(out, batch, train_chars, route=True, **kw)
    plain = L.shape_terms(out, batch, train_chars, route=False, **kw)
    for k in routed:
        assert torch.allclose(routed[k], plain[k], rtol=1e-5, atol=1e-7), k
        assert float(routed[k].detach()) > 0, k
    limb_params = {limb: list(model.shape_module.limbs[limb].parameters()) for limb in LIMB_NAMES}
    gate = list(model.gate.parameters())
    for limb in LIMB_NAMES:
        own_routed = grads(routed[f"R_{limb}"], limb_params[limb])
        own_plain = grads(plain[f"R_{limb}"], limb_params[limb])
        assert own_routed.abs().sum() > 0
        assert torch.allclose(own_routed, own_plain, rtol=1e-4, atol=1e-7)
        for other in LIMB_NAMES:
            if other != limb:
                assert grads(routed[f"R_{other}"], limb_params[limb]).abs().max() == 0, (limb, other)
        assert grads(routed["attract"], limb_params[limb]).abs().max() == 0
    # the crotch weights make the plain left-leg term reach the right-leg MLP: routing removes it
    assert grads(plain["R_left_leg"], limb_params["right_leg"]).abs().sum() > 0
    for k in [f"R_{limb}" for limb in LIMB_NAMES] + ["attract"]:
        g_r, g_p = grads(routed[k], gate), grads(plain[k], gate)
        assert g_p.abs().sum() > 0, k
        assert torch.allclose(g_r, 0.5 * g_p, rtol=1e-4, atol=1e-8), k


def test_stage2_objective_matches_autograd_definition(motions, train_chars):
    """The one-backward stage-2 objective gives each limb MLP ∇(L_ret + R_ℓ) and the gate
    ∇(L_ret + 0.5 (Σ R + A)), computed here term by term with autograd.grad."""
    cfg = tiny_config(dead_zones=(0.0, 0.0, 0.0, 0.0), contact_threshold=0.15, vertex_samples=32)
    tr = Trainer(cfg, "unused", motions, train_chars, progress=False)
    tr.model = perturbed_model(1)
    q = torch.cat([pushed_pose(t=WINDOW), random_pose(1, WINDOW, seed=3, spread=0.3)], dim=0)
    batch = manual_batch(train_chars, q, [1, 2], [2, 1], samples=32)
    out = tr._forward(batch)
    routed = tr.stage2_losses(batch, out=out, route=True)
    plain = tr.stage2_losses(batch, out=out, route=False)
    limb_params = {limb: list(tr.model.shape_module.limbs[limb].parameters()) for limb in LIMB_NAMES}
    gate = list(tr.model.gate.parameters())
    total = grads(routed["total"], [p for ps in limb_params.values() for p in ps] + gate)
    expect = []
    for limb in LIMB_NAMES:
        expect.append(grads(plain["ret"] + plain[f"R_{limb}"], limb_params[limb]))
    shape_sum = sum(plain[f"R_{limb}"] for limb in LIMB_NAMES) + plain["attract"]
    expect.append(grads(plain["ret"] + 0.5 * shape_sum, gate))
    expect = torch.cat(expect)
    assert float(plain["attract"].detach()) > 0 and expect.abs().sum() > 0
    assert torch.allclose(total, expect, rtol=1e-4, atol=1e-7)


# ============================================================================ training


@pytest.mark.parametrize("semantic_inputs", [False, True])
def test_overfit_fixed_batch(motions, train_chars, semantic_inputs):
    cfg = tiny_config(stage1=StageConfig(1, 1, 4, 3e-3, 0), stage2=StageConfig(1, 1, 4, 3e-3, 0),
                      model=dict(TINY_MODEL, gate_ones_prob=0.0, semantic_inputs=semantic_inputs))
    tr = Trainer(cfg, "unused", motions, train_chars, progress=False)
    tr.model.set_normalization(compute_normalization(motions, train_chars))
    batch = tr.sampler.batch(np.random.default_rng(0), np.arange(4) % motions.num_windows)
    for stage in (1, 2):
        opt, _, _, _ = tr._setup_stage(stage)
        tr._train_modes(stage)
        first = None
        for _ in range(25):
            terms = tr.stage1_losses(batch) if stage == 1 else tr.stage2_losses(batch)
            loss = terms["total"] - (cfg.weights.adv * terms["adv"])  # the adversary is fixed here
            first = float(loss.detach()) if first is None else first
            opt.zero_grad()
            loss.backward()
            opt.step()
        last = tr.stage1_losses(batch) if stage == 1 else tr.stage2_losses(batch)
        last = float((last["total"] - cfg.weights.adv * last["adv"]).detach())
        assert last < 0.8 * first, (stage, first, last)


def _flat_state(module) -> dict:
    return {k: v.clone() for k, v in module.state_dict().items()}


class Stop(Exception):
    pass


def test_training_run_resume_and_model_file(tmp_path, motions, train_chars, characters):
    from r2et_blender.r2et.model_io import load_model
    from r2et_blender.core.types import Character, Motion

    cfg = tiny_config(model=dict(TINY_MODEL, dropout=0.2, shape_dropout=0.2))
    full = Trainer(cfg, tmp_path / "full", motions, train_chars, progress=False)
    final = full.run((1, 2))
    assert final is not None and final.is_file() and (tmp_path / "full" / "final.npz").is_file()
    for name in ("config.json", "checkpoint.pt", "stage1.pt", "losses.csv", "curves.png"):
        assert (tmp_path / "full" / name).is_file(), name

    # stage 2 leaves ΔF_s and the discriminator untouched
    s1 = Trainer.read_checkpoint(tmp_path / "full" / "stage1.pt")
    end = Trainer.read_checkpoint(tmp_path / "full" / "checkpoint.pt")
    for key in s1["model"]:
        if key.startswith("skeleton_module.") or key.startswith("normalization."):
            assert torch.equal(s1["model"][key], end["model"][key]), key
    for key in s1["disc"]:
        assert torch.equal(s1["disc"][key], end["disc"][key]), key
    changed = [k for k in s1["model"] if k.startswith(("shape_module.", "gate.")) and
               not torch.equal(s1["model"][k], end["model"][k])]
    assert changed

    # interrupted after stage-1 epoch 1 and after stage-2 epoch 1, then resumed: same weights
    def stopper(after):
        calls = {"n": 0}
        original = Trainer._write_checkpoint

        def hook(self, state, path=None):
            original(self, state, path)
            if path is None:
                calls["n"] += 1
                if calls["n"] == after:
                    raise Stop()
        return hook

    out = tmp_path / "resumed"
    orig = Trainer._write_checkpoint
    try:
        Trainer._write_checkpoint = stopper(1)
        with pytest.raises(Stop):
            Trainer(cfg, out, motions, train_chars, progress=False).run((1, 2))
        Trainer._write_checkpoint = stopper(2)  # finish stage 1, run stage-2 epoch 1, stop
        with pytest.raises(Stop):
            Trainer(cfg, out, motions, train_chars, progress=False).run((1, 2), resume=True)
    finally:
        Trainer._write_checkpoint = orig
    with pytest.raises(Exception, match="resume"):
        Trainer(cfg, out, motions, train_chars, progress=False).run((1, 2))
    Trainer(cfg, out, motions, train_chars, progress=False).run((1, 2), resume=True)
    a = Trainer.read_checkpoint(tmp_path / "full" / "checkpoint.pt")
    b = Trainer.read_checkpoint(out / "checkpoint.pt")
    for part in ("model", "disc"):
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), (part, key)
    assert a["global_step"] == b["global_step"] == 12
    rows_a = (tmp_path / "full" / "losses.csv").read_text().splitlines()
    rows_b = (out / "losses.csv").read_text().splitlines()
    assert len(rows_a) == len(rows_b) == 13
    assert [r.split(",")[3] for r in rows_a] == [r.split(",")[3] for r in rows_b]  # same totals

    # the model file loads and retargets
    model, config, meta = load_model(final)
    assert config.window == WINDOW and "CC BY-NC" in meta["licence"] and meta["stages"] == [1, 2]
    assert meta["train_config"]["preset"] == "tiny" and meta["training_seconds"] >= 0
    ch = characters[1]
    start = int(motions.windows[0])
    rots = motions.rotations[start:start + 40].astype(np.float64)
    motion = Motion(name="m", rotations=rots, root_positions=np.zeros((40, 3)) + [0, 0.95, 0], fps=30.0,
                    offsets=motions.offsets[0].astype(np.float64))
    target = Character(name=ch.name, offsets=ch.offsets, present=ch.present, vertices=ch.vertices,
                       faces=ch.faces, weights=ch.weights)
    result = R2ETMethod(model).retarget(motion, target)
    assert result.rotations.shape == (40, 22, 4) and np.isfinite(result.rotations).all()
    assert np.allclose(np.linalg.norm(result.rotations, axis=-1), 1.0, atol=1e-9)


def test_stage2_from_stage1_file(tmp_path, motions, train_chars):
    cfg = tiny_config(stage1=StageConfig(1, 2, 2, 1e-3, 0), stage2=StageConfig(1, 2, 2, 1e-3, 0))
    Trainer(cfg, tmp_path / "a", motions, train_chars, progress=False).run((1,))
    with pytest.raises(Exception):
        Trainer(cfg, tmp_path / "b", motions, train_chars, progress=False).run((2,))
    path = Trainer(cfg, tmp_path / "b", motions, train_chars, progress=False).run(
        (2,), init=tmp_path / "a" / "stage1.pt")
    assert path.is_file()


def test_cli_reports_missing_data(tmp_path, capsys):
    from r2et_blender.training import cli

    code = cli.main(["--preset", "cpu", "--out", str(tmp_path / "run"), "--cache", str(tmp_path / "nocache"),
                     "--quiet"])
    assert code == 2
    assert "train.npz not found" in capsys.readouterr().err
    assert cli.main(["--preset", "nope", "--out", str(tmp_path / "run")]) == 2


def test_skeleton_jitter_scales_groups_and_keeps_same_pairs():
    import numpy as np
    import torch

    from r2et_blender.training.data import BatchSampler

    g = torch.rand(6, 22, 3) + 0.1
    same = np.array([True, False, True, False, True, False])
    ga, gb = BatchSampler._jitter(np.random.default_rng(0), g, g.clone(), same, 0.1)
    assert torch.equal(ga[same], gb[same]) and not torch.equal(ga[~same], gb[~same])
    assert torch.equal(ga[:, 0], g[:, 0])  # the hips' place is kept
    ratio = (ga / g)[..., 0]
    assert torch.allclose(ratio[:, 6:14], ratio[:, 6:7].expand(-1, 8))  # one factor per group
    assert not torch.allclose(ratio[:, 6], ratio[:, 14])


def test_attraction_routed_to_own_arm(train_chars):
    """attract_to_arms: each arm MLP gets exactly its hand's attraction gradient (the plain
    gradient of the attraction, which only that arm moves), the legs none, the gate half."""
    model = perturbed_model()
    q = torch.cat([pushed_pose(), pushed_pose()], dim=0)
    batch = manual_batch(train_chars, q, [2, 0], [2, 2])
    out = model(batch.q_A, batch.gamma_A, batch.gamma_B, batch.phi_A, batch.phi_B)
    contact = {k: torch.ones(2, q.shape[1], dtype=torch.bool) for k in ("left_hand", "right_hand")}
    kw = dict(dead_zones=(0, 0, 0, 0), contact=contact)
    routed = L.shape_terms(out, batch, train_chars, route=True, attract_to_arms=True, **kw)
    plain = L.shape_terms(out, batch, train_chars, route=False, **kw)
    assert torch.allclose(routed["attract"], plain["attract"], rtol=1e-5, atol=1e-7)
    limb_params = {limb: list(model.shape_module.limbs[limb].parameters()) for limb in LIMB_NAMES}
    for limb in ("left_arm", "right_arm"):
        g_r, g_p = grads(routed["attract"], limb_params[limb]), grads(plain["attract"], limb_params[limb])
        assert g_p.abs().sum() > 0, limb
        assert torch.allclose(g_r, g_p, rtol=1e-4, atol=1e-8), limb
    for limb in ("left_leg", "right_leg"):
        assert grads(routed["attract"], limb_params[limb]).abs().max() == 0
    gate = list(model.gate.parameters())
    assert torch.allclose(grads(routed["attract"], gate), 0.5 * grads(plain["attract"], gate), rtol=1e-4, atol=1e-8)
    scaled = L.shape_terms(out, batch, train_chars, route=True, attract_to_arms=True, arm_factor=0.1, **kw)
    g_s, g_p = grads(scaled["attract"], limb_params["left_arm"]), grads(plain["attract"], limb_params["left_arm"])
    assert torch.allclose(g_s, 0.1 * g_p, rtol=1e-4, atol=1e-9)
    assert torch.allclose(grads(scaled["attract"], gate), 0.5 * grads(plain["attract"], gate), rtol=1e-4, atol=1e-8)
    # the repulsive terms keep their routing
    for limb in LIMB_NAMES:
        for other in LIMB_NAMES:
            if other != limb:
                assert grads(routed[f"R_{other}"], limb_params[limb]).abs().max() == 0


def test_smoothness_loss_zero_for_copy_and_grows_with_wobble(train_chars):
    q = random_pose(2, 1, seed=5, spread=0.3).expand(2, WINDOW, 22, 4).contiguous()  # a held pose
    batch = manual_batch(train_chars, q, [0, 1], [1, 0])
    assert float(L.smoothness_loss(q, q, batch.gamma_B, batch.height_B)) == 0.0
    # a constant residual adds no acceleration to a held pose...
    from r2et_blender.r2et import torch_quaternion as TQ
    small = torch.tensor([0.999, 0.0447, 0.0, 0.0]).expand_as(q)
    const = float(L.smoothness_loss(TQ.multiply(q, small / small.norm(dim=-1, keepdim=True)), q, batch.gamma_B, batch.height_B))
    # ...a residual that flips sign every frame adds a lot
    sign = torch.tensor([1.0, -1.0]).repeat(WINDOW // 2)[None, :, None, None]
    wob = torch.cat((small[..., :1], small[..., 1:] * sign), dim=-1)
    wobbly = float(L.smoothness_loss(TQ.multiply(q, wob / wob.norm(dim=-1, keepdim=True)), q, batch.gamma_B, batch.height_B))
    assert const < 1e-6 and wobbly > 1.0


def test_posture_jitter_is_a_held_unit_rotation_offset(motions, train_chars):
    from r2et_blender.training.data import BatchSampler
    sampler = BatchSampler(motions, train_chars)
    idx = np.arange(3) % motions.num_windows
    plain = sampler.batch(np.random.default_rng(4), idx)
    jit = sampler.batch(np.random.default_rng(4), idx, posture_jitter_deg=12.0)
    q, p = jit.q_A.double(), plain.q_A.double()
    assert torch.allclose(q.norm(dim=-1), torch.ones(q.shape[:-1], dtype=q.dtype), atol=1e-5)
    assert torch.allclose(q[:, :, 0], p[:, :, 0], atol=1e-6)          # the root is left alone
    # the offset r = p⁻¹ q is the same on every frame of a window, and not the identity
    conj = p * torch.tensor([1.0, -1, -1, -1], dtype=p.dtype)
    w = (conj[..., 0] * q[..., 0] - (conj[..., 1:] * q[..., 1:]).sum(-1)).abs()  # |real part of p⁻¹q|
    assert torch.allclose(w, w[:, :1].expand_as(w), atol=1e-5)
    assert float(w[:, :, 1:].min()) < 0.9999


def test_skeleton_mix_blends_training_skeletons(motions, train_chars):
    from r2et_blender.training.data import BatchSampler
    sampler = BatchSampler(motions, train_chars)
    idx = np.arange(8) % motions.num_windows
    b = sampler.batch(np.random.default_rng(7), idx, skeleton_mix=True)
    plain = sampler.batch(np.random.default_rng(7), idx)
    assert torch.equal(b.char_A, plain.char_A) if isinstance(b.char_A, torch.Tensor) else np.array_equal(b.char_A, plain.char_A)
    same = np.asarray(b.char_A == b.char_B)
    assert torch.allclose(b.gamma_A[same], b.gamma_B[same])                 # A = B pairs keep one skeleton
    assert not torch.allclose(b.gamma_A, plain.gamma_A)
    lo = torch.stack([c.offsets for c in train_chars]).min(0).values - 1e-6
    hi = torch.stack([c.offsets for c in train_chars]).max(0).values + 1e-6
    for g in (b.gamma_A, b.gamma_B):                                        # blends stay inside the cast's range
        assert bool(((g >= lo) & (g <= hi)).all())
    assert torch.allclose(b.height_A, torch.as_tensor([float(skeleton.height(g.numpy().astype(np.float64))) for g in b.gamma_A]), atol=1e-4)


def test_two_sided_attraction_also_pulls_sunken_hands_out(train_chars):
    q = pushed_pose()
    batch = manual_batch(train_chars, q, [0], [0])
    contact = L.contact_masks(batch, train_chars, threshold=0.02)
    wide = manual_batch(train_chars, q, [0], [1])  # a broader B: some hand vertices sink into its body
    one = L.shape_terms(FakeOut(q), wide, train_chars, contact=contact, route=False)
    two = L.shape_terms(FakeOut(q), wide, train_chars, contact=contact, route=False, two_sided=True)
    assert float(two["attract"]) > float(one["attract"]) > 0
    for limb in LIMB_NAMES:  # the repulsive terms do not change
        assert float(two[f"R_{limb}"]) == float(one[f"R_{limb}"])


def test_nearest_attraction_is_smallest_when_the_hand_rests_on_the_body(train_chars):
    """The mean over the hand's vertices keeps falling as a touching hand sinks into the belly;
    the nearest vertex's distance (two-sided) is smallest with the hand on the surface."""
    tpose = kinematics.rest_positions(train_chars[0].offsets.numpy().astype(np.float64))
    contact = {k: torch.ones(1, 2, dtype=torch.bool) for k in ("left_hand", "right_hand")}

    def attract(depth, **kw):
        q = identity((1, 2, 22))
        belly = tpose[2] + [0.0, 0.0, 0.07 - depth]
        for side, (arm, fore) in ((1, (15, 16)), (-1, (19, 20))):
            q[0, :, arm], q[0, :, fore] = reach(tpose, side, belly + [0.08 * side, 0.0, 0.0])
        b = manual_batch(train_chars, q, [0], [0])
        return float(L.shape_terms(FakeOut(q), b, train_chars, contact=contact, route=False, **kw)["attract"])

    depths = (-0.06, 0.0, 0.06)  # 6 cm off the belly, on it, 6 cm into it
    mean = [attract(d) for d in depths]
    assert mean[0] > mean[1] > mean[2] > 0
    near = [attract(d, nearest=True, two_sided=True) for d in depths]
    assert near[1] < near[0] and near[1] < near[2]
    one_sided = [attract(d, nearest=True) for d in depths]
    assert one_sided[0] > 0 and one_sided[1] == one_sided[2] == 0.0


def test_stage2_with_contact_features_starts_from_a_stage1_without_them(tmp_path, motions, train_chars):
    """A stage 1 trained without the contact inputs starts a stage 2 with them: ΔF_s and the
    discriminator come from the file, ΔF_g (at the identity) and F_w start fresh; the features the
    networks see in training are the torch twin's, and they move the shape output."""
    from r2et_blender.core import contact_features as CF

    cfg = tiny_config(stage1=StageConfig(1, 2, 2, 1e-3, 0), stage2=StageConfig(1, 2, 2, 1e-3, 0))
    Trainer(cfg, tmp_path / "a", motions, train_chars, progress=False).run((1,))
    s1 = Trainer.read_checkpoint(tmp_path / "a" / "stage1.pt")
    model = dict(TINY_MODEL, contact_features=True)
    cfg2 = tiny_config(model=model, stage1=StageConfig(1, 2, 2, 1e-3, 0), stage2=StageConfig(1, 2, 2, 1e-3, 0),
                       contact_source_dropout=0.5)
    trainer = Trainer(cfg2, tmp_path / "b", motions, train_chars, progress=False)
    trainer._load_weights(s1, stage1_only=True)
    mine = trainer.model.state_dict()
    for key, value in s1["model"].items():
        if key.startswith("skeleton_module."):
            assert torch.equal(mine[key], value), key
    width = trainer.model.shape_module.limbs["left_arm"][0].in_features
    assert width == 22 * 10 + CF.NUM_FEATURES
    batch = trainer.sampler.batch(np.random.default_rng(0), np.arange(4) % motions.num_windows)
    with torch.no_grad():
        out = trainer._forward(batch, contact=True)
    # fresh ΔF_g is the identity, whatever the features
    assert torch.allclose(out.q_shape, out.q_sem, atol=1e-5)
    with pytest.raises(RuntimeError, match="size mismatch"):
        Trainer(cfg2, tmp_path / "c", motions, train_chars, progress=False)._load_weights(s1)
    path = trainer.run((2,), init=tmp_path / "a" / "stage1.pt")
    assert path.is_file()
