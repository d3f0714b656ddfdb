"""Saturations: actuator saturation (3) and the generalized saturation functions (42)-(44).

Scalar functions on plain floats: the 1 kHz loop calls them a few times per cycle and plain
Python beats numpy by an order of magnitude at this size.
"""
from __future__ import annotations

import math


def sat(x: float) -> float:
    """Standard saturation: sign(x) min(|x|, 1) (Assumption 1)."""
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


def actuator(u: float, T: float) -> float:
    """(3): tau_i = T_i sat(u_i / T_i), written as a clamp so that |tau| <= T exactly."""
    return T if u > T else (-T if u < -T else u)


def sigma_h(x: float, M: float) -> float:
    """(42): sigma_h(x; M) = M sat(x / M), the hard saturation."""
    return M if x > M else (-M if x < -M else x)


def sigma_s(x: float, L: float, M: float) -> float:
    """(43)-(44): linear inside +-L, then a tanh tail that approaches +-M (strictly increasing)."""
    if -L <= x <= L:
        return x
    if M == L:
        return L if x > 0 else -L
    # clamped: once tanh rounds to 1.0, L + (M - L) tanh can exceed M by an ulp (Definition 1(b))
    if x > 0:
        y = L + (M - L) * math.tanh((x - L) / (M - L))
        return y if y < M else M
    y = -L + (M - L) * math.tanh((x + L) / (M - L))
    return y if y > -M else -M


def sigma_s_prime(x: float, L: float, M: float) -> float:
    """Derivative of (43)-(44): 1 inside +-L, sech^2 of the tail argument outside (so sigma'_M = 1)."""
    if -L <= x <= L:
        return 1.0
    if M == L:
        return 0.0
    a = (abs(x) - L) / (M - L)
    c = math.cosh(a) if a < 350.0 else math.inf
    return 1.0 / (c * c)


def sigma_s_array(x, L: float, M: float):
    """sigma_s of (43)-(44) on a numpy array, the same arithmetic as the scalar form (tests hold
    them equal to the last bit: math.tanh per element, rtexo/libm.py)."""
    import numpy as np

    from rtexo import libm
    if M == L:
        return np.where(np.abs(x) <= L, x, np.sign(x) * L)
    x = np.asarray(x, dtype=float)
    out = x.copy()
    tail = np.abs(x) > L                      # the tail's tanh only where it applies
    if tail.any():
        xt = x[tail]
        s = np.sign(xt)
        out[tail] = np.clip(s * L + (M - L) * libm.tanh((xt - s * L) / (M - L)), -M, M)
    return out


def sigma_s_inverse(y, L: float, M: float):
    """The inverse of sigma_s on (-M, M), for numpy arrays (a value at or beyond +-M maps to the
    inverse of +-M (1 - 1e-9): a finite, very large argument)."""
    import numpy as np

    from rtexo import libm
    y = np.asarray(y, dtype=float)
    if M == L:
        return y
    out = y.copy()
    tail = np.abs(y) > L                      # the tail's arctanh only where it applies
    if tail.any():
        yc = np.clip(y[tail], -M * (1 - 1e-9), M * (1 - 1e-9))
        out[tail] = np.sign(yc) * (L + (M - L) * libm.arctanh(np.clip((np.abs(yc) - L) / (M - L), 0.0, 1.0 - 1e-16)))
    return out
