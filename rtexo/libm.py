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
