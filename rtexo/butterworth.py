"""Digital Butterworth low- and high-pass filters as second-order sections, designed with numpy only.

The controller designs its EMG filters at start-up; `scipy.signal` takes about 1 s to import (it
loads scipy.stats, scipy.interpolate, scipy.optimize, ...), which is most of a controller's
start-up. This module is the path `scipy.signal.butter(N, f, btype, fs=fs, output="sos")` takes
for btype "lowpass" and "highpass": the analog prototype (`buttap`), its frequency transform
(`lp2lp_zpk`, `lp2hp_zpk`), the bilinear transform (`bilinear_zpk`) and the "nearest" pairing of
poles and zeros into sections (`zpk2sos`), each operation in the same order on the same numpy
types, so the coefficients are scipy's bit for bit (tests/test_emg.py compares them over orders
1-8 and a grid of cut-offs). Ported from SciPy 1.17 (BSD-3-Clause, Copyright (c) 2001-2002
Enthought, Inc. and 2003-2024 SciPy Developers).
"""
from __future__ import annotations

import numpy as np

__all__ = ["butter_sos"]


def butter_sos(order: int, cutoff_hz: float, btype: str, fs: float) -> np.ndarray:
    """(sections, 6) array [b0, b1, b2, 1, a1, a2] of an order-`order` Butterworth filter with its
    -3 dB point at cutoff_hz, sampled at fs; btype "lowpass" or "highpass"."""
    if btype not in ("lowpass", "highpass"):
        raise ValueError(f"btype must be 'lowpass' or 'highpass', not {btype!r}")
    if abs(int(order)) != order or order < 1:
        raise ValueError(f"filter order must be a positive integer, not {order!r}")
    fs = float(fs)
    wn = np.asarray(cutoff_hz, dtype=np.float64) / (fs / 2)
    if not 0 < wn < 1:
        raise ValueError(f"digital filter critical frequencies must be 0 < Wn < fs/2 (fs={fs} -> fs/2={fs / 2})")
    # analog prototype (buttap): no zeros, and the middle m is 0, so an odd order has an exactly
    # real pole; scipy designs digital filters on the normalised rate fs = 2
    m = np.arange(-order + 1, order, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * order))
    fs_norm = 2.0
    warped = float(2 * fs_norm * np.tan(np.pi * wn / fs_norm))
    if btype == "lowpass":                      # lp2lp_zpk
        z, p, k = np.zeros(0), warped * p, warped ** order
    else:                                       # lp2hp_zpk: the zeros at infinity move to 0
        z, p, k = np.zeros(order), warped / p, np.real(1.0 / np.prod(-p))
    # bilinear_zpk
    fs2 = 2.0 * fs_norm
    z_z = np.concatenate(((fs2 + z) / (fs2 - z), -np.ones(order - z.shape[0])))
    p_z = (fs2 + p) / (fs2 - p)
    k_z = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    return _zpk2sos_nearest(z_z, p_z, k_z)


def _cplxreal(z):
    z = np.atleast_1d(z)
    if z.size == 0:
        return z, z
    tol = 100 * np.finfo((1.0 * z).dtype).eps
    z = z[np.lexsort((abs(z.imag), z.real))]
    real_indices = abs(z.imag) <= tol * abs(z)
    zr = z[real_indices].real
    if len(zr) == len(z):
        return np.array([]), zr
    z = z[~real_indices]
    zp = z[z.imag > 0]
    zn = z[z.imag < 0]
    if len(zp) != len(zn):
        raise ValueError("array contains a complex value with no matching conjugate")
    same_real = np.diff(zp.real) <= tol * abs(zp[:-1])
    diffs = np.diff(np.concatenate(([0], same_real, [0])))
    run_starts = np.nonzero(diffs > 0)[0]
    run_stops = np.nonzero(diffs < 0)[0]
    for i in range(len(run_starts)):
        start, stop = run_starts[i], run_stops[i] + 1
        for chunk in (zp[start:stop], zn[start:stop]):
            chunk[...] = chunk[np.lexsort([abs(chunk.imag)])]
    if any(abs(zp - zn.conj()) > tol * abs(zn)):
        raise ValueError("array contains a complex value with no matching conjugate")
    return (zp + zn.conj()) / 2, zr


def _nearest_idx(fro, to, which):
    order = np.argsort(np.abs(fro - to))
    if which == "any":
        return order[0]
    mask = np.isreal(fro[order])
    if which == "complex":
        mask = ~mask
    return order[np.nonzero(mask)[0][0]]


def _poly(seq_of_zeros):
    seq_of_zeros = np.atleast_1d(np.asarray(seq_of_zeros))
    if seq_of_zeros.shape[0] == 0:
        return np.asarray(1.0, dtype=np.real(seq_of_zeros).dtype)
    a = np.ones((1,), dtype=seq_of_zeros.dtype)
    one = np.ones_like(seq_of_zeros[0])
    for zero in seq_of_zeros:
        a = np.convolve(a, np.stack((one, -zero)), mode="full")
    if np.iscomplexobj(a):
        roots = np.asarray(seq_of_zeros, dtype=np.complex128)
        if np.all(np.sort(np.imag(roots)) == np.sort(np.imag(np.conj(roots)))):
            a = np.asarray(np.real(a), copy=True)
    return a


def _single_zpksos(z, p):
    sos = np.zeros(6)
    z, p = np.asarray(z), np.asarray(p)
    k = np.asarray(1, dtype=np.result_type(np.real(z), np.real(p), 1))
    b = np.atleast_1d(np.multiply(np.atleast_1d(k), _poly(z)))
    a = np.atleast_1d(np.asarray(_poly(p)))
    sos[3 - len(b):3] = b
    sos[6 - len(a):6] = a
    return sos


def _zpk2sos_nearest(z, p, k):
    k = np.asarray(k)
    p = np.concatenate((p, np.zeros(max(len(z) - len(p), 0))))
    z = np.concatenate((z, np.zeros(max(len(p) - len(z), 0))))
    n_sections = (max(len(p), len(z)) + 1) // 2
    if len(p) % 2 == 1:
        p = np.concatenate((p, [0.0]))
        z = np.concatenate((z, [0.0]))
    z = np.concatenate(_cplxreal(z))
    p = np.concatenate(_cplxreal(p))
    k = k.real

    def idx_worst(p):
        return np.argmin(np.abs(1 - np.abs(p)))

    sos = np.zeros((n_sections, 6))
    for si in range(n_sections - 1, -1, -1):
        p1_idx = idx_worst(p)
        p1 = p[p1_idx]
        p = np.delete(p, p1_idx)
        if np.isreal(p1) and np.isreal(p).sum() == 0:
            z1_idx = _nearest_idx(z, p1, "real")
            z1 = z[z1_idx]
            z = np.delete(z, z1_idx)
            sos[si] = _single_zpksos([z1, 0], [p1, 0])
        elif len(p) + 1 == len(z) and not np.isreal(p1) and np.isreal(p).sum() == 1 and np.isreal(z).sum() == 1:
            z1_idx = _nearest_idx(z, p1, "complex")
            z1 = z[z1_idx]
            z = np.delete(z, z1_idx)
            sos[si] = _single_zpksos([z1, z1.conj()], [p1, p1.conj()])
        else:
            if np.isreal(p1):
                prealidx = np.flatnonzero(np.isreal(p))
                p2_idx = prealidx[idx_worst(p[prealidx])]
                p2 = p[p2_idx]
                p = np.delete(p, p2_idx)
            else:
                p2 = p1.conj()
            if len(z) > 0:
                z1_idx = _nearest_idx(z, p1, "any")
                z1 = z[z1_idx]
                z = np.delete(z, z1_idx)
                if not np.isreal(z1):
                    sos[si] = _single_zpksos([z1, z1.conj()], [p1, p2])
                elif len(z) > 0:
                    z2_idx = _nearest_idx(z, p1, "real")
                    z2 = z[z2_idx]
                    z = np.delete(z, z2_idx)
                    sos[si] = _single_zpksos([z1, z2], [p1, p2])
                else:
                    sos[si] = _single_zpksos([z1], [p1, p2])
            else:
                sos[si] = _single_zpksos([], [p1, p2])
    sos[0][:3] *= k
    return sos
