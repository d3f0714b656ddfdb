"""Elementwise transcendental functions on numpy arrays that give the same bits on every CPU.

numpy picks its ufunc loops by the CPU it runs on: with AVX-512 its float64 ``exp``, ``sin``,
``cos`` (and SVML's ``tanh``, ``arctanh``, ``log1p``, ...) are numpy's own vector code, on AVX2
``tanh`` is, elsewhere they are the C library's. Each is accurate to about an ulp, but not the
same ulp, and a 36 s closed-loop run amplifies one ulp in the wearer's EMG to ~1e-9 in its RMS:
the paper run's digests then depend on the machine (found on a fresh machine without AVX-512,
whose digests differed from those recorded on one with it). The simulation's numbers go through
these instead: Python's ``math`` (the C library, the same on every x86-64 of one distribution)
per element. tests/test_simulate.py holds the run's digests equal with numpy's dispatch turned
down to the baseline (NPY_DISABLE_CPU_FEATURES).

The arrays here are blocks of at most a few thousand samples, built off the 1 kHz path; the
cost is ~50 ns an element."""
from __future__ import annotations

import math

import numpy as np


def _lift(f, doc: str):
    def g(x):
        a = np.asarray(x, dtype=float)
        out = np.fromiter(map(f, a.ravel().tolist()), dtype=float, count=a.size)
        return out.reshape(a.shape)
    g.__name__ = f.__name__
    g.__doc__ = doc
    return g


_EXP_MAX = 709.782712893384                  # math.exp overflows (raises) beyond this


def exp(x):
    """math.exp per element (inf past the float range, as numpy's)."""
    a = np.asarray(x, dtype=float)
    big = a > _EXP_MAX
    if big.any():
        out = _exp_lifted(np.where(big, 0.0, a))
        out[big] = math.inf
        return out
    return _exp_lifted(a)


_exp_lifted = _lift(math.exp, "math.exp per element, below its overflow")
sin = _lift(math.sin, "math.sin per element")
cos = _lift(math.cos, "math.cos per element")
tanh = _lift(math.tanh, "math.tanh per element")
log1p = _lift(math.log1p, "math.log1p per element (arguments > -1)")
arctanh = _lift(math.atanh, "math.atanh per element (arguments in (-1, 1))")


_TAYLOR_TOL = math.ldexp(1.0, -60)


def expm(a) -> list[list[float]]:
    """The matrix exponential of a small square matrix, in Python floats: the same bits on every
    CPU. scipy.linalg.expm multiplies through BLAS, and OpenBLAS picks its kernels by the CPU (its
    AVX-512 dgemm sums in another order than its AVX2 one), so the impedance filter's ZOH
    coefficients, and with them a whole closed-loop run, differed in the last bits between
    machines (found on a machine with AVX-512: OPENBLAS_CORETYPE=SkylakeX gave other digests than
    Haswell or Prescott). Scaling and squaring: A / 2^s with its infinity norm at most 1/2, the
    Taylor series to the first term below 2^-60 of the norm's (at most 16 terms), in Horner form,
    then s squarings; every product a correctly rounded math.fsum, in a fixed order. For the
    matrices of rtexo.impedance at 1 kHz it is within about 1e-14 of the exact exponential entry
    by entry, closer than scipy's Pade form (tests/test_impedance.py)."""
    m = np.asarray(a, dtype=float).tolist()
    n = len(m)
    if any(len(row) != n for row in m):
        raise ValueError("expm needs a square matrix")
    norm = max((math.fsum(abs(v) for v in row) for row in m), default=0.0)
    if not math.isfinite(norm):
        raise ValueError("expm of a matrix with a non-finite entry")
    s = max(0, math.frexp(norm)[1] + 1) if norm > 0.5 else 0    # norm / 2^s <= 1/2
    scale = math.ldexp(1.0, -s)
    x = [[v * scale for v in row] for row in m]
    eta = norm * scale
    terms, bound = 1, eta                    # bound = eta^terms / terms!, the first term left out
    while terms < 16 and bound > _TAYLOR_TOL:
        terms += 1
        bound *= eta / terms
    cols = range(n)

    def mul(p, q):
        qt = list(zip(*q))
        return [[math.fsum([u * v for u, v in zip(row, col)]) for col in qt] for row in p]

    # Horner form of sum_{j<terms} X^j / j!:  I + X (I + X/2 (I + ... (I + X/(terms-1))))
    result = [[float(i == j) for j in cols] for i in cols]
    for j in range(terms - 1, 0, -1):
        term = mul(x, result)
        result = [[float(r == c) + term[r][c] / j for c in cols] for r in cols]
    for _ in range(s):
        result = mul(result, result)
    return result
