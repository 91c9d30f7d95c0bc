"""Torch-free R²ET inference: the forward pass of :class:`r2et_blender.core.model.R2ET` (eval
mode) in numpy, on the weights written by :func:`r2et_blender.core.model_io.export_numpy`.

A stock Blender ships numpy but not torch; this backend lets the add-on run the bundled model
there. It reproduces the torch modules exactly (see :mod:`r2et_blender.core.model`):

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
(:func:`r2et_blender.core.r2et_inference.retarget`). ``dtype=np.float64`` reproduces a float64
torch model to rounding (~1e-12; Cephes erf). Frames are evaluated all at once (no per-frame
loop).

This module must never import torch (directly or through another module): the tests check it.
"""
from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from . import contact_features, contact_pull, semantic_inputs, skeleton
from .blend import blend_coefficients, blend_numpy
from .errors import R2ETError
from .r2et_inference import DEFAULT_SMOOTHING_S, InferenceSettings
from .types import Character, Motion, RetargetResult

__all__ = [
    "NPZ_FORMAT_VERSION",
    "NumpyR2ET",
    "NumpyR2ETMethod",
    "register_numpy_methods",
    "load_cached",
    "erf",
    "gelu",
    "sinusoidal_encoding",
    "character_shape",
]

NUM_JOINTS = skeleton.NUM_JOINTS
NPZ_FORMAT_VERSION = 1
"""Must equal :data:`r2et_blender.core.model_io.NPZ_FORMAT_VERSION` (checked by the tests)."""

SHAPE_JOINT_ORDER: tuple[int, ...] = tuple(j for limb in skeleton.LIMB_JOINTS.values() for j in limb)
_NORM_PREFIX = "normalization."
_NORM_KEYS = {"q_mean": (NUM_JOINTS, 4), "q_std": (NUM_JOINTS, 4), "offset_mean": (NUM_JOINTS, 3),
              "offset_std": (NUM_JOINTS, 3), "phi_mean": (NUM_JOINTS, 3)}
_LN_EPS = 1e-5  # torch.nn.LayerNorm default
_QNORM_EPS = 1e-12  # torch_ops.qnormalize
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
SKELETON_RESIDUALS = ("data_mean", "identity")
"""Values of ``R2ETConfig.skeleton_residual`` (defined here, torch-free, for both backends)."""

# Config fields the forward pass needs (all written by R2ETConfig.to_dict()).
_INT_FIELDS = ("q_token", "q_width", "q_heads", "q_mlp", "q_layers",
               "skel_token", "skel_width", "skel_heads", "skel_mlp", "skel_layers")
_TUPLE_FIELDS = ("decoder_hidden", "shape_hidden", "gate_hidden")
_FLOAT_FIELDS = ("dropout", "shape_dropout", "gate_dropout", "strength")


# ============================================================================ numerics


# Cephes (ndtr.c) rational approximations of erf / erfc; |error| < 3e-16 against math.erf.
_ERF_T = (9.60497373987051638749E0, 9.00260197203842689217E1, 2.23200534594684319226E3,
          7.00332514112805075473E3, 5.55923013010394962768E4)
_ERF_U = (1.0, 3.35617141647503099647E1, 5.21357949780152679795E2, 4.59432382970980127987E3,
          2.26290000613890934246E4, 4.92673942608635921086E4)
_ERFC_P = (2.46196981473530512524E-10, 5.64189564831068821977E-1, 7.46321056442269912687E0,
           4.86371970985681366614E1, 1.96520832956077098242E2, 5.26445194995477358631E2,
           9.34528527171957607540E2, 1.02755188689515710272E3, 5.57535335369399327526E2)
_ERFC_Q = (1.0, 1.32281951154744992508E1, 8.67072140885989742329E1, 3.54937778887819891062E2,
           9.75708501743205489753E2, 1.82390916687909736289E3, 2.24633760818710981792E3,
           1.65666309194161350182E3, 5.57535340817727675546E2)
_ERFC_R = (5.64189583547755073984E-1, 1.27536670759978104416E0, 5.01905042251180477414E0,
           6.16021097993053585195E0, 7.40974269950448939160E0, 2.97886665372100240670E0)
_ERFC_S = (1.0, 2.26052863220117276590E0, 9.39603524938001434673E0, 1.20489539808096656605E1,
           1.70814450747565897222E1, 9.60896809063285878198E0, 3.36907645100081516050E0)


def _polevl(x: np.ndarray, coeffs) -> np.ndarray:
    r = np.full_like(x, coeffs[0])
    for c in coeffs[1:]:
        r *= x
        r += c
    return r


def erf(x) -> np.ndarray:
    """Error function, vectorised, float64 (Cephes rational approximations: erf on |x| ≤ 1,
    1 − erfc beyond; ±1 past |x| = 6, where erfc < 2e-17)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.empty_like(x)
    ax = np.abs(x)
    small = ax <= 1.0
    xs = x[small]
    z = xs * xs
    out[small] = xs * _polevl(z, _ERF_T) / _polevl(z, _ERF_U)
    mid = ~small & (ax < 6.0)
    a = ax[mid]
    erfc = np.exp(-a * a) * _polevl(a, _ERFC_P) / _polevl(a, _ERFC_Q)
    out[mid] = np.copysign(1.0 - erfc, x[mid])
    far = ax >= 6.0
    out[far] = np.sign(x[far])
    out[np.isnan(x)] = np.nan
    return out


_GELU_BLOCK = 1 << 14
"""Elements per block of :func:`gelu` (blocks that stay in the CPU cache are ~4× faster than
whole-array passes over millions of elements)."""


# Abramowitz & Stegun 7.1.26: erfc(z) = t·(a1 + t·(a2 + t·(a3 + t·(a4 + t·a5))))·exp(−z²) with
# t = 1/(1 + p·z), z ≥ 0, |error| ≤ 1.5e-7 (the form of torch's vectorised float32 erf on CPU).
_AS_P = 0.3275911
_AS_A = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)


def _gelu_float32(x: np.ndarray) -> np.ndarray:
    """GELU in float32 without masks: ``x·Φ(x) = max(x, 0) − |x|·Φ(−|x|)`` with
    ``Φ(−|x|) = erfc(|x|/√2)/2`` by A&S 7.1.26 (no cancellation for x < 0); |error| ≤ 1e-7·|x|
    plus float32 rounding. Works in cache-sized blocks on preallocated buffers."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    out = np.empty_like(x)
    src, dst = x.reshape(-1), out.reshape(-1)
    f = np.float32
    p = f(_AS_P / math.sqrt(2.0))
    a = [f(0.5 * c) for c in _AS_A]  # the ½ of Φ = erfc/2 folded into the coefficients
    one, minus_half = f(1.0), f(-0.5)
    size = min(_GELU_BLOCK, src.size)
    z, t, r = (np.empty(size, dtype=np.float32) for _ in range(3))
    for i in range(0, src.size, _GELU_BLOCK):
        xb, ob = src[i:i + _GELU_BLOCK], dst[i:i + _GELU_BLOCK]
        k = xb.size
        zb, tb, rb = z[:k], t[:k], r[:k]
        np.abs(xb, out=zb)
        np.multiply(zb, p, out=tb)
        tb += one
        np.reciprocal(tb, out=tb)                   # t = 1 / (1 + p·|x|/√2)
        np.multiply(tb, a[4], out=rb)
        for c in a[3::-1]:
            rb += c
            rb *= tb
        np.multiply(zb, zb, out=tb)
        tb *= minus_half
        np.exp(tb, out=tb)                          # exp(−x²/2)
        rb *= tb                                    # Φ(−|x|)
        rb *= zb
        np.maximum(xb, f(0.0), out=ob)
        ob -= rb
    return out


def gelu(x: np.ndarray) -> np.ndarray:
    """Exact GELU ``x·Φ(x) = x/2·(1 + erf(x/√2))`` (torch's default ``nn.GELU()``), in x's dtype:
    float32 input by the float32 A&S form (:func:`_gelu_float32`), anything else with the
    float64 Cephes erf."""
    if np.asarray(x).dtype == np.float32:
        return _gelu_float32(x)
    x = np.ascontiguousarray(x)
    out = np.empty_like(x)
    src, dst = x.reshape(-1), out.reshape(-1)
    for i in range(0, src.size, _GELU_BLOCK):
        xb = src[i:i + _GELU_BLOCK].astype(np.float64)
        e = erf(xb * (1.0 / math.sqrt(2.0)))
        e += 1.0
        e *= xb
        e *= 0.5
        dst[i:i + _GELU_BLOCK] = e
    return out


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Overflow-free logistic function."""
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def sinusoidal_encoding(length: int, width: int) -> np.ndarray:
    """(length, width) sinusoidal positional encoding (sin on even channels, cos on odd),
    computed in float64 and rounded to float32 like the torch buffer."""
    pos = np.arange(length, dtype=np.float64)[:, None]
    div = np.exp(np.arange(0, width, 2, dtype=np.float64) * (-math.log(10000.0) / width))
    pe = np.zeros((length, width), dtype=np.float64)
    pe[:, 0::2] = np.sin(pos * div)
    pe[:, 1::2] = np.cos(pos * div)
    return pe.astype(np.float32)


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` arrays (broadcast)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack((aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw), axis=-1)


def qnormalize(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _QNORM_EPS)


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


# ============================================================================ file layout


def _mlp_layer_indices(n_layers: int, dropout: float) -> list[int]:
    """Indices of the Linear layers in ``model.mlp(...)``'s nn.Sequential."""
    step = 3 if dropout > 0 else 2  # Linear, ReLU(, Dropout)
    return [i * step for i in range(n_layers)]


def _expected_shapes(cfg: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """State-dict names and shapes of the network weights of ``R2ET(config)`` (normalisation
    excluded), mirroring the torch module tree."""
    shapes: dict[str, tuple[int, ...]] = {}

    def linear(prefix: str, n_in: int, n_out: int, bias: bool = True) -> None:
        shapes[prefix + ".weight"] = (n_out, n_in)
        if bias:
            shapes[prefix + ".bias"] = (n_out,)

    def encoder(prefix: str, in_dim: int, token: int, width: int, mlp_hidden: int, layers: int) -> None:
        linear(prefix + ".embed", in_dim, token)
        for i in range(layers):
            dim = token if i == 0 else width
            p = f"{prefix}.blocks.{i}"
            linear(p + ".attn.qkv", dim, 3 * dim, bias=False)
            linear(p + ".attn.proj", dim, width)
            shapes[p + ".norm.weight"] = (width,)
            shapes[p + ".norm.bias"] = (width,)
            linear(p + ".mlp.0", width, mlp_hidden)
            linear(p + ".mlp.3", mlp_hidden, width)

    def mlp(prefix: str, sizes: list[int], dropout: float) -> None:
        for k, idx in enumerate(_mlp_layer_indices(len(sizes) - 1, dropout)):
            linear(f"{prefix}.{idx}", sizes[k], sizes[k + 1])

    q_in = 4 + (semantic_inputs.NUM_INPUTS if cfg.get("semantic_inputs") else 0)
    encoder("skeleton_module.q_encoder", q_in, cfg["q_token"], cfg["q_width"], cfg["q_mlp"], cfg["q_layers"])
    encoder("skeleton_module.skel_encoder", 3, cfg["skel_token"], cfg["skel_width"], cfg["skel_mlp"],
            cfg["skel_layers"])
    width = cfg["q_width"] + 2 * cfg["skel_width"]
    mlp("skeleton_module.decoder", [width, *cfg["decoder_hidden"], 4], 0.0)
    in_dim = (NUM_JOINTS * 10 + (contact_features.NUM_FEATURES if cfg.get("contact_features") else 0)
              + (contact_pull.NUM_INPUTS if cfg.get("contact_pull") else 0))
    for name, joints in skeleton.LIMB_JOINTS.items():
        mlp(f"shape_module.limbs.{name}", [in_dim, *cfg["shape_hidden"], 4 * len(joints)],
            cfg["shape_dropout"])
    mlp("gate.net", [in_dim, *cfg["gate_hidden"], NUM_JOINTS], cfg["gate_dropout"])
    return shapes


def _read_config(name: str, raw: Any) -> dict[str, Any]:
    try:
        data = json.loads(str(raw))
    except (TypeError, ValueError) as exc:
        raise R2ETError(f"{name} has an unreadable config (__config__ is not JSON: {exc})") from None
    if not isinstance(data, dict):
        raise R2ETError(f"{name} has an invalid config (__config__ is not a JSON object)")
    cfg: dict[str, Any] = dict(data)
    for key in _INT_FIELDS + _TUPLE_FIELDS + _FLOAT_FIELDS:
        if key not in data:
            raise R2ETError(f"{name} has an invalid config: field {key} is missing")
        v = data[key]
        if key in _INT_FIELDS:
            ok = isinstance(v, int) and not isinstance(v, bool) and v >= 1
        elif key in _TUPLE_FIELDS:
            ok = isinstance(v, list) and all(isinstance(e, int) and not isinstance(e, bool) and e >= 1 for e in v)
            v = tuple(v) if ok else v
        else:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            v = float(v) if ok else v
        if not ok:
            raise R2ETError(f"{name} has an invalid config: field {key} = {data[key]!r}")
        cfg[key] = v
    residual = cfg.get("skeleton_residual", "data_mean")  # absent in files written before the field
    if residual not in SKELETON_RESIDUALS:
        raise R2ETError(f"{name} has an invalid config: skeleton_residual = {residual!r}")
    cfg["skeleton_residual"] = residual
    contact = cfg.get("contact_features", False)  # absent in files written before the field
    if not isinstance(contact, bool):
        raise R2ETError(f"{name} has an invalid config: contact_features = {contact!r}")
    cfg["contact_features"] = contact
    sem = cfg.get("semantic_inputs", False)  # absent in files written before the field
    if not isinstance(sem, bool):
        raise R2ETError(f"{name} has an invalid config: semantic_inputs = {sem!r}")
    cfg["semantic_inputs"] = sem
    pull = cfg.get("contact_pull", False)  # absent in files written before the field
    if not isinstance(pull, bool) or (pull and not contact):
        raise R2ETError(f"{name} has an invalid config: contact_pull = {pull!r} (it needs contact_features)")
    cfg["contact_pull"] = pull
    for what in ("q", "skel"):
        heads = cfg[f"{what}_heads"]
        if cfg[f"{what}_token"] % heads or cfg[f"{what}_width"] % heads:
            raise R2ETError(f"{name} has an invalid config: {what}_heads={heads} must divide"
                            f" {what}_token and {what}_width")
    return cfg


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an .npz (read eagerly, so a truncated member fails here)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, RuntimeError) as exc:
        text = str(exc).strip()
        reason = text.splitlines()[0][:120] if text else type(exc).__name__
        raise R2ETError(f"{path.name} is not a readable R²ET numpy weights file (corrupt or truncated?):"
                        f" {reason}") from None


# ============================================================================ the model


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
        _validate(name, self.config, self.arrays, self.normalization)
        self._build()

    # ---------------------------------------------------------------- loading

    @classmethod
    def load(cls, path_npz, dtype=np.float32) -> "NumpyR2ET":
        """Read an ``.npz`` written by :func:`r2et_blender.core.model_io.export_numpy`.

        Raises :class:`R2ETError` with a one-line message when the file is missing, unreadable,
        of another format version, or when its arrays do not match its config.
        """
        path = Path(path_npz)
        if not path.is_file():
            raise R2ETError(f"R²ET numpy weights file not found: {path}")
        data = _read_npz(path)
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
        config = _read_config(path.name, data["__config__"])
        meta: dict = {}
        if "__meta__" in data:
            try:
                meta = json.loads(str(data["__meta__"]))
            except ValueError:
                raise R2ETError(f"{path.name} has unreadable metadata (__meta__ is not JSON)") from None
            if not isinstance(meta, dict):
                raise R2ETError(f"{path.name} has invalid metadata (__meta__ is not a JSON object)")
        norm = {k[len(_NORM_PREFIX):]: v for k, v in data.items() if k.startswith(_NORM_PREFIX)}
        arrays = {k: v for k, v in data.items() if not k.startswith(_NORM_PREFIX) and not k.startswith("__")}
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
            return [lin(f"{prefix}.{i}") for i in _mlp_layer_indices(n_layers, dropout)]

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
        """ΔF_s on standardised inputs → raw Δq_s (B, T, 22, 4)."""
        b, t, j, c = q_std.shape
        zq = self._encode(q_std.reshape(b * t, j, c), self._q_encoder)     # (B·T, 22, Wq)
        zs = self._encode(np.concatenate((g_a, g_b), axis=0), self._skel_encoder)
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
        dq_s = qnormalize(raw_s * self._q_std + origin.astype(raw_s.dtype))
        return qmul(q_A, dq_s), dq_s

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
        dq_limbs = qnormalize(raw_g * self._limb_std + self._limb_mean)
        dq_g = np.zeros_like(q_sem)
        dq_g[..., 0] = 1.0
        dq_g[:, :, self._joints] = dq_limbs
        q_shape = q_sem.copy()
        q_shape[:, :, self._joints] = qmul(q_sem[:, :, self._joints], dq_limbs)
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


def weights_mismatch(name: str, missing, unexpected, wrong) -> str:
    """The one-line error for a weights file whose arrays do not fit its config (up to three
    names per kind); shared with the torch loader (:mod:`.model_io`)."""
    parts = []
    for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
        if keys:
            more = f" (+{len(keys) - 3} more)" if len(keys) > 3 else ""
            parts.append(f"{label}: {', '.join(keys[:3])}{more}")
    return f"{name}: its weights do not match its config ({'; '.join(parts)})"


def _validate(name: str, config: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
              normalization: Mapping[str, np.ndarray]) -> None:
    expected = _expected_shapes(config)
    missing = sorted(set(expected) - set(arrays))
    unexpected = sorted(set(arrays) - set(expected))
    wrong = sorted(k for k in set(expected) & set(arrays) if tuple(arrays[k].shape) != expected[k])
    if missing or unexpected or wrong:
        raise R2ETError(weights_mismatch(name, missing, unexpected, wrong))
    nmissing = [k for k in _NORM_KEYS if k not in normalization]
    if nmissing:
        raise R2ETError(f"{name} has invalid normalisation statistics: lacks "
                        + ", ".join(_NORM_PREFIX + k for k in nmissing))
    for k, shape in _NORM_KEYS.items():
        if tuple(normalization[k].shape) != shape:
            raise R2ETError(f"{name} has invalid normalisation statistics: {k} has shape"
                            f" {tuple(normalization[k].shape)}, expected {shape}")
    if not (np.all(normalization["q_std"] > 0) and np.all(normalization["offset_std"] > 0)):
        raise R2ETError(f"{name} has invalid normalisation statistics: standard deviations must be positive")
    bad = next((k for k, v in {**arrays, **normalization}.items() if not np.all(np.isfinite(v))), None)
    if bad is not None:
        raise R2ETError(f"{name} is damaged: {bad} holds non-finite values")


# ============================================================================ retargeting method


from .r2et_inference import character_shape  # noqa: E402,F401  (re-exported)


class NumpyR2ETMethod(InferenceSettings):
    """R²ET behind the :class:`~r2et_blender.core.methods.RetargetMethod` interface, torch-free.

    Same behaviour and ``info`` as :class:`r2et_blender.core.model.R2ETMethod`: φ_B from the
    target's mesh (zeros without one); φ_A from ``motion.source``'s mesh, else ``source_shape``,
    else the training data's mean φ (zeros for both with a meshless target); root motion is Copy's
    (scaled by h_B / h_A); inputs are rounded to float32 like the torch method's.
    """

    name = "r2et"
    label = "R²ET"
    description = "Residual retargeting network (R²ET, CVPR 2023): skeleton- and shape-aware"
    backend = "numpy"

    def __init__(self, model: NumpyR2ET, strength: float | None = None, joint_weights=None, joint_modes=None,
                 source_shape=None, chunk_frames: int = 1024, meta: dict | None = None,
                 smoothing_s: float = DEFAULT_SMOOTHING_S, guard: bool = True,
                 contact_step: bool = True, checks: bool = True):
        self.model = model
        self._set_inference(model.strength if strength is None else strength, joint_weights, joint_modes,
                            source_shape, chunk_frames, smoothing_s, model.meta if meta is None else meta, guard,
                            contact_step, checks)

    @classmethod
    def from_file(cls, path, dtype=np.float32, **kwargs) -> "NumpyR2ETMethod":
        return cls(NumpyR2ET.load(path, dtype=dtype), **kwargs)

    def retarget(self, motion: Motion, character: Character) -> RetargetResult:
        from . import r2et_inference

        model = self.model

        class Networks:
            @staticmethod
            def skeleton(q, g_a, g_b):
                return model.skeleton_stage(q, g_a, g_b)[0]

            @staticmethod
            def shape(q_sem, g_b, p_a, p_b, contact):
                return model.shape_stage(q_sem, g_b, p_a, p_b, contact=contact)[:2]

        return r2et_inference.retarget(self, motion, character, Networks, self.model.phi_mean, backend="numpy",
                                       contact_features=bool(self.model.config.get("contact_features")))


# ============================================================================ registration


_LOADED: dict[tuple[str, float, str], NumpyR2ET] = {}


def load_cached(path, dtype=np.float32) -> NumpyR2ET:
    """The model of an .npz, loaded once per file version (shared by the variants)."""
    path = os.fspath(path)
    mtime = os.path.getmtime(path) if os.path.exists(path) else -1.0
    key = (os.path.abspath(path), mtime, np.dtype(dtype).name)
    if key not in _LOADED:
        model = NumpyR2ET.load(path, dtype=dtype)
        _LOADED.clear()
        _LOADED[key] = model
    return _LOADED[key]


from .methods import VARIANTS  # noqa: E402  (the one table of variants, re-exported)


def register_numpy_methods(npz_path, dtype=np.float32, **method_kwargs) -> None:
    """Register the :data:`VARIANTS` (``r2et``, ``r2et_wo_gw``, ``r2et_wo_w``, ``r2et_no_guard``, ``r2et_no_step``, ``r2et_no_checks``) on the numpy backend with the weights
    of ``npz_path`` (read on first use, re-read when the file changes). Replaces any torch
    registration of the same names. ``method_kwargs`` go to every :class:`NumpyR2ETMethod`;
    a variant's own settings (w/oGW's strength, w/oW's fixed weights) take precedence."""
    from . import methods

    path = os.fspath(npz_path)

    def variant(name: str, label: str, description: str, kwargs: dict):
        def factory() -> NumpyR2ETMethod:
            m = NumpyR2ETMethod(load_cached(path, dtype), **{**method_kwargs, **kwargs})
            m.name, m.label, m.description = name, label, description
            return m
        return factory

    for name, label, description, kwargs in VARIANTS:
        methods.register_method(name, variant(name, label, description, kwargs))
