"""Torch-free R²ET inference: the forward pass of :class:`.torch_model.R2ET` (eval
mode) in numpy, on the weights written by :func:`.model_io.export_numpy`.

A stock Blender ships numpy but not torch; this backend lets the add-on run the bundled model
there. It reproduces the torch modules exactly (see :mod:`.torch_networks`):

- standardisation: quaternions are sign-canonicalised to ``w >= 0`` and then standardised with
  the per-joint statistics; rest offsets are standardised; outputs are de-standardised and
  normalised (``q / max(|q|, 1e-12)``);
- attention: q/k/v keep the token width ``d`` and the heads split it, the scale is ``d^-1/2``,
  no bias on the q/k/v projection; the first transformer block of an encoder has no residual on
  the attention when its width changes; LayerNorm (eps 1e-5) before the MLP only; exact (erf)
  GELU;
- ΔF_s decoder on ``√W·[z_q, z_A, z_B] + PE`` (sinusoidal positional encoding, float32 like the
  torch buffer), evaluated in the factored form of ``SkeletonAwareModule.forward``;
- ΔF_g limb MLPs on ``22 × [φ_A, φ_B, std(q^γ)]``, composed on the right on the limb joints;
- F_w on ``22 × [std(γ_B), φ_B, std(q^γ)]``, sigmoid; deterministic (no dropout, no all-ones
  replacement).

The arithmetic runs in float32 by default, weights and activations, like the torch model (about
twice as fast as float64; GELU's erf is then the float32 Abramowitz–Stegun form torch's CPU
kernel uses, |error| ≤ 1.5e-7); the callers renormalise the output quaternions in float64
(:func:`.inference.retarget`). ``dtype=np.float64`` reproduces a float64
torch model to rounding (~1e-12; Cephes erf). Frames are evaluated all at once (no per-frame
loop).

This module must never import torch (directly or through another module): the tests check it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..core import contact_features, contact_pull, semantic_inputs, skeleton
from ..core import quaternion as Q
from ..core.blend import blend_numpy
from ..core.errors import R2ETError
from . import config as config_module
from .config import SHAPE_JOINT_ORDER
from .numerics import gelu, sigmoid, sinusoidal_encoding
from .weights_format import NORM_PREFIX, NPZ_FORMAT_VERSION, check_arrays, mlp_layer_indices, read_config, read_npz

__all__ = ["NumpyR2ET"]

NUM_JOINTS = skeleton.NUM_JOINTS
_LN_EPS = 1e-5  # torch.nn.LayerNorm default
_QNORM_EPS = 1e-12  # torch_quaternion.normalize
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _unit(q: np.ndarray) -> np.ndarray:
    """``q / max(|q|, 1e-12)``, as :func:`.torch_quaternion.normalize`."""
    return Q.normalize(q, _QNORM_EPS)


def _linear(x: np.ndarray, layer: tuple[np.ndarray, np.ndarray | None]) -> np.ndarray:
    w, b = layer  # w is stored transposed: (in, out)
    # One 2-D product: a stacked (..., n, in) @ (in, out) runs one small BLAS call per stack entry.
    y = (x.reshape(-1, x.shape[-1]) @ w).reshape(x.shape[:-1] + (w.shape[1],))
    if b is not None:
        y += b
    return y


def _mlp(x: np.ndarray, layers: list) -> np.ndarray:
    """Linear layers with ReLU between them (none after the last); dropout is off in eval."""
    for i, layer in enumerate(layers):
        x = _linear(x, layer)
        if i < len(layers) - 1:
            np.maximum(x, 0.0, out=x)
    return x


def _layer_norm(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    xc = x - x.mean(axis=-1, keepdims=True)
    # the variance as one contraction and the rest in place: half the passes over the activations
    sd = np.einsum("...i,...i->...", xc, xc)[..., None]
    sd *= 1.0 / x.shape[-1]
    sd += _LN_EPS
    np.sqrt(sd, out=sd)
    xc /= sd
    xc *= weight
    xc += bias
    return xc


class NumpyR2ET:
    """R²ET inference (ΔF_s, ΔF_g, F_w with their statistics) in numpy. See :meth:`load` and
    :meth:`forward`."""

    def __init__(self, config: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                 normalization: Mapping[str, np.ndarray], meta: dict | None = None,
                 dtype=np.float32, name: str = "weights"):
        self.config = dict(config)
        self.meta = dict(meta or {})
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
            raise R2ETError("NumpyR2ET: dtype must be float32 or float64")
        self.arrays = {k: np.asarray(v, dtype=np.float32) for k, v in arrays.items()}
        """The float32 weights as stored (state-dict names, torch layout)."""
        self.normalization = {k: np.asarray(v, dtype=np.float32) for k, v in normalization.items()}
        """The float32 statistics (``q_mean``, ``q_std``, ``offset_mean``, ``offset_std``, ``phi_mean``)."""
        check_arrays(name, self.config, self.arrays, self.normalization)
        self._build()

    # ---------------------------------------------------------------- loading

    @classmethod
    def load(cls, path_npz, dtype=np.float32) -> "NumpyR2ET":
        """Read an ``.npz`` written by :func:`r2et_blender.r2et.model_io.export_numpy`.

        Raises :class:`R2ETError` with a one-line message when the file is missing, unreadable,
        of another format version, or when its arrays do not match its config.
        """
        path = Path(path_npz)
        if not path.is_file():
            raise R2ETError(f"R²ET numpy weights file not found: {path}")
        data = read_npz(path)
        if "__config__" not in data or "__format_version__" not in data:
            raise R2ETError(f"{path.name} is not an R²ET numpy weights file (no __config__/__format_version__;"
                            " write it with model_io.export_numpy)")
        try:
            version = int(data["__format_version__"])
        except (TypeError, ValueError):
            version = None
        if version != NPZ_FORMAT_VERSION:
            raise R2ETError(f"{path.name} has R²ET numpy format version {version!r}; this version of"
                            f" r2et-blender reads version {NPZ_FORMAT_VERSION} (re-export the model)")
        config = read_config(path.name, data["__config__"])
        meta: dict = {}
        if "__meta__" in data:
            try:
                meta = json.loads(str(data["__meta__"]))
            except ValueError:
                raise R2ETError(f"{path.name} has unreadable metadata (__meta__ is not JSON)") from None
            if not isinstance(meta, dict):
                raise R2ETError(f"{path.name} has invalid metadata (__meta__ is not a JSON object)")
        norm = {k[len(NORM_PREFIX):]: v for k, v in data.items() if k.startswith(NORM_PREFIX)}
        arrays = {k: v for k, v in data.items() if not k.startswith(NORM_PREFIX) and not k.startswith("__")}
        return cls(config, arrays, norm, meta=meta, dtype=dtype, name=path.name)

    def astype(self, dtype) -> "NumpyR2ET":
        """The same model computing in another dtype (float32 or float64)."""
        return NumpyR2ET(self.config, self.arrays, self.normalization, self.meta, dtype)

    def _build(self) -> None:
        c, a, dt = self.config, self.arrays, self.dtype

        def lin(prefix: str):
            w = np.ascontiguousarray(a[prefix + ".weight"].T, dtype=dt)
            b = a.get(prefix + ".bias")
            return w, (None if b is None else b.astype(dt))

        def mlp(prefix: str, n_layers: int, dropout: float):
            return [lin(f"{prefix}.{i}") for i in mlp_layer_indices(n_layers, dropout)]

        def encoder(prefix: str, token: int, width: int, heads: int, layers: int):
            blocks = []
            for i in range(layers):
                p = f"{prefix}.blocks.{i}"
                dim = token if i == 0 else width
                blocks.append({
                    "dim": dim, "heads": heads, "scale": dim ** -0.5, "residual": dim == width,
                    "qkv": lin(p + ".attn.qkv")[0], "proj": lin(p + ".attn.proj"),
                    "norm": (a[p + ".norm.weight"].astype(dt), a[p + ".norm.bias"].astype(dt)),
                    "mlp0": lin(p + ".mlp.0"), "mlp3": lin(p + ".mlp.3"),
                })
            return {"embed": lin(prefix + ".embed"), "blocks": blocks}

        self._q_encoder = encoder("skeleton_module.q_encoder", c["q_token"], c["q_width"], c["q_heads"],
                                  c["q_layers"])
        self._skel_encoder = encoder("skeleton_module.skel_encoder", c["skel_token"], c["skel_width"],
                                     c["skel_heads"], c["skel_layers"])
        width = c["q_width"] + 2 * c["skel_width"]
        self.embed_scale = math.sqrt(width)
        decoder = mlp("skeleton_module.decoder", len(c["decoder_hidden"]) + 1, 0.0)
        w_first, b_first = decoder[0]  # (width, H)
        qw, sw = c["q_width"], c["skel_width"]
        self._dec_wq = np.ascontiguousarray(w_first[:qw])
        self._dec_wa = np.ascontiguousarray(w_first[qw:qw + sw])
        self._dec_wb = np.ascontiguousarray(w_first[qw + sw:])
        # Positional term of the first decoder layer (+ its bias): the same for every sequence.
        self._dec_pos = sinusoidal_encoding(NUM_JOINTS, width).astype(dt) @ w_first + b_first
        self._decoder_rest = decoder[1:]
        n_shape = len(c["shape_hidden"]) + 1
        self._limbs = [(len(joints), mlp(f"shape_module.limbs.{name}", n_shape, c["shape_dropout"]))
                       for name, joints in skeleton.LIMB_JOINTS.items()]
        self._gate = mlp("gate.net", len(c["gate_hidden"]) + 1, c["gate_dropout"])
        n = {k: v.astype(dt) for k, v in self.normalization.items()}
        self._q_mean, self._q_std = n["q_mean"], n["q_std"]
        self._off_mean, self._off_std = n["offset_mean"], n["offset_std"]
        self._joints = np.array(SHAPE_JOINT_ORDER, dtype=np.intp)
        self._limb_mean, self._limb_std = n["q_mean"][self._joints], n["q_std"][self._joints]

    # ---------------------------------------------------------------- pieces

    @property
    def phi_mean(self) -> np.ndarray:
        """(22, 3) the training data's mean shape descriptor (float32 as stored)."""
        return self.normalization["phi_mean"]

    @property
    def strength(self) -> float:
        return float(self.config["strength"])

    def standardize_q(self, q: np.ndarray) -> np.ndarray:
        """Canonicalise to w >= 0, then standardise with the per-joint statistics."""
        q = np.where(q[..., :1] < 0, -q, q)
        return (q - self._q_mean) / self._q_std

    def _block(self, x: np.ndarray, blk: dict) -> np.ndarray:
        n, t, d = x.shape
        h = blk["heads"]
        qkv = (x @ blk["qkv"]).reshape(n, t, 3, h, d // h).transpose(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]                                   # (n, h, t, d/h)
        s = (q @ k.transpose(0, 1, 3, 2)) * blk["scale"]
        s -= s.max(axis=-1, keepdims=True)
        np.exp(s, out=s)
        s /= s.sum(axis=-1, keepdims=True)
        out = (s @ v).transpose(0, 2, 1, 3).reshape(n, t, d)
        a = _linear(out, blk["proj"])
        x = x + a if blk["residual"] else a
        m = _linear(_layer_norm(x, *blk["norm"]), blk["mlp0"])
        m = gelu(m)
        return x + _linear(m, blk["mlp3"])

    def _encode(self, x: np.ndarray, enc: dict) -> np.ndarray:
        x = _linear(x, enc["embed"])
        for blk in enc["blocks"]:
            x = self._block(x, blk)
        return x

    def skeleton_module(self, q_std: np.ndarray, g_a: np.ndarray, g_b: np.ndarray) -> np.ndarray:
        """ΔF_s on standardised inputs → raw Δq_s (B, T, 22, 4); the frames in blocks of
        :data:`.config.BLOCK_FRAMES`."""
        zs = self._encode(np.concatenate((g_a, g_b), axis=0), self._skel_encoder)
        t = q_std.shape[1]
        if t > config_module.BLOCK_FRAMES:
            step = config_module.BLOCK_FRAMES
            return np.concatenate([self._skeleton_frames(q_std[:, s:s + step], zs) for s in range(0, t, step)], axis=1)
        return self._skeleton_frames(q_std, zs)

    def _skeleton_frames(self, q_std: np.ndarray, zs: np.ndarray) -> np.ndarray:
        b, t, j, c = q_std.shape
        zq = self._encode(q_std.reshape(b * t, j, c), self._q_encoder)     # (B·T, 22, Wq)
        za, zb = zs[:b], zs[b:]
        s = self.embed_scale
        per_seq = s * (za @ self._dec_wa + zb @ self._dec_wb) + self._dec_pos   # (B, 22, H)
        h = (s * (zq @ self._dec_wq)).reshape(b, t, j, -1) + per_seq[:, None]
        for layer in self._decoder_rest:
            np.maximum(h, 0.0, out=h)
            h = _linear(h, layer)
        return h

    # ---------------------------------------------------------------- forward

    def skeleton_stage(self, q_A, gamma_A, gamma_B) -> tuple[np.ndarray, np.ndarray]:
        """ΔF_s: (q^γ, Δq_s) of q_A (B, T, 22, 4) and offsets (B, 22, 3), in the model's dtype."""
        dt = self.dtype
        q_A = np.asarray(q_A, dtype=dt)
        gamma_A, gamma_B = np.asarray(gamma_A, dtype=dt), np.asarray(gamma_B, dtype=dt)
        g_a = (gamma_A - self._off_mean) / self._off_std
        g_b = (gamma_B - self._off_mean) / self._off_std
        q_tokens = self.standardize_q(q_A)
        if self.config.get("semantic_inputs"):
            extra = semantic_inputs.semantic_inputs(q_A, gamma_A[:, None], gamma_B[:, None]).astype(dt)
            q_tokens = np.concatenate((q_tokens, extra), axis=-1)
        raw_s = self.skeleton_module(q_tokens, g_a, g_b)
        origin = self._q_mean if self.config.get("skeleton_residual", "data_mean") == "data_mean" else _IDENTITY
        dq_s = _unit(raw_s * self._q_std + origin.astype(raw_s.dtype))
        return Q.multiply(q_A, dq_s), dq_s

    def shape_stage(self, q_sem, gamma_B, phi_A, phi_B, contact=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ΔF_g and F_w on q^γ (B, T, 22, 4): (q^{γ+φ}, w (B, T, 22), Δq_g); ``contact`` as in
        :meth:`forward`."""
        dt = self.dtype
        q_sem = np.asarray(q_sem, dtype=dt)
        gamma_B = np.asarray(gamma_B, dtype=dt)
        phi_A, phi_B = np.asarray(phi_A, dtype=dt), np.asarray(phi_B, dtype=dt)
        b, t, j, _ = q_sem.shape
        g_b = (gamma_B - self._off_mean) / self._off_std
        q_in = self.standardize_q(q_sem)

        def per_frame(x):
            return np.broadcast_to(x[:, None], (b, t, j, 3))

        shape_in = np.concatenate((per_frame(phi_A), per_frame(phi_B), q_in), axis=-1).reshape(b, t, j * 10)
        gate_in = np.concatenate((per_frame(g_b), per_frame(phi_B), q_in), axis=-1).reshape(b, t, j * 10)
        if self.config.get("contact_features"):
            feats = contact_features.absent((b, t)) if contact is None else contact(q_sem)
            feats = np.asarray(feats, dtype=dt)
            if feats.shape != (b, t, contact_features.NUM_FEATURES):
                raise ValueError(f"contact features must be ({b}, {t}, {contact_features.NUM_FEATURES}),"
                                 f" got {feats.shape}")
            if self.config.get("contact_pull"):
                pull = contact_pull.pull_inputs(q_sem, gamma_B, feats)
                feats = np.concatenate((feats, pull.astype(dt)), axis=-1)
            shape_in = np.concatenate((shape_in, feats), axis=-1)
            gate_in = np.concatenate((gate_in, feats), axis=-1)

        # ΔF_g on the limb joints
        raw_g = np.concatenate([_mlp(shape_in, layers).reshape(b, t, n, 4) for n, layers in self._limbs], axis=-2)
        dq_limbs = _unit(raw_g * self._limb_std + self._limb_mean)
        dq_g = np.zeros_like(q_sem)
        dq_g[..., 0] = 1.0
        dq_g[:, :, self._joints] = dq_limbs
        q_shape = q_sem.copy()
        q_shape[:, :, self._joints] = Q.multiply(q_sem[:, :, self._joints], dq_limbs)
        # F_w
        return q_shape, sigmoid(_mlp(gate_in, self._gate)), dq_g

    def forward(self, q_A, gamma_A, gamma_B, phi_A, phi_B, strength: float | None = None,
                contact=None) -> dict[str, np.ndarray]:
        """Retarget a batch of poses (eval mode, deterministic).

        Args:
            q_A: (B, T, 22, 4) unit quaternions (w, x, y, z), source local rotations.
            gamma_A, gamma_B: (B, 22, 3) rest offsets of source and target (metres).
            phi_A, phi_B: (B, 22, 3) shape descriptors (zeros for a character without a mesh).
            strength: when given, the result also holds the final blend ``q`` with this k.
            contact: with the config's ``contact_features``, a callable mapping q^γ (B, T, 22, 4)
                to the contact features (B, T, NUM_FEATURES) of :mod:`.contact_features`; None =
                no body geometry known (:func:`.contact_features.absent`).

        Returns a dict of arrays in the model's dtype: ``q_copy`` (the input), ``q_sem`` = q_A ⊗
        Δq_s, ``q_shape`` = q_sem ⊗ Δq_g (limb joints), ``w`` (B, T, 22) the gate, ``dq_s``,
        ``dq_g`` (unit residuals), and ``q`` when ``strength`` is given.
        """
        dt = self.dtype
        q_A = np.asarray(q_A, dtype=dt)
        if q_A.ndim != 4 or q_A.shape[2:] != (NUM_JOINTS, 4):
            raise ValueError(f"q_A must be (B, T, 22, 4), got {q_A.shape}")
        b, t, j, _ = q_A.shape
        ins = []
        for name, x in (("gamma_A", gamma_A), ("gamma_B", gamma_B), ("phi_A", phi_A), ("phi_B", phi_B)):
            x = np.asarray(x, dtype=dt)
            if x.shape != (b, j, 3):
                raise ValueError(f"{name} must be ({b}, 22, 3), got {x.shape}")
            ins.append(x)
        gamma_A, gamma_B, phi_A, phi_B = ins
        q_sem, dq_s = self.skeleton_stage(q_A, gamma_A, gamma_B)
        q_shape, w, dq_g = self.shape_stage(q_sem, gamma_B, phi_A, phi_B, contact)
        out = {"q_copy": q_A, "q_sem": q_sem, "q_shape": q_shape, "w": w, "dq_s": dq_s, "dq_g": dq_g}
        if strength is not None:
            out["q"] = blend_numpy(q_sem, q_shape, w, strength)
        return out

    __call__ = forward
