"""The numerics of the numpy backend that numpy lacks: erf, torch's exact GELU (float32 and
float64 forms), an overflow-free sigmoid, and the sinusoidal positional encoding that both
backends use (the torch networks turn it into their buffer, so the two cannot drift apart).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["erf", "gelu", "sigmoid", "sinusoidal_encoding"]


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
    computed in float64 and rounded to float32 (the torch networks' buffer is this array)."""
    pos = np.arange(length, dtype=np.float64)[:, None]
    div = np.exp(np.arange(0, width, 2, dtype=np.float64) * (-math.log(10000.0) / width))
    pe = np.zeros((length, width), dtype=np.float64)
    pe[:, 0::2] = np.sin(pos * div)
    pe[:, 1::2] = np.cos(pos * div)
    return pe.astype(np.float32)
