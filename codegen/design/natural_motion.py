"""Natural-motion frequency (paper sec. 2.3, 3.3.1): PSD of the residual vibration after a w_A-only move."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import welch


@dataclass(frozen=True)
class Spectrum:
    freqs_hz: np.ndarray
    psd: np.ndarray
    peak_hz: float


def peak_frequency(signals: np.ndarray, fs: float, nperseg_s: float = 4.0, zero_pad: int = 16,
                   min_hz: float = 0.0, detrend: str = "constant") -> Spectrum:
    """Welch PSD of the columns of ``signals`` (summed after normalizing each to unit variance),
    the largest peak refined by a parabola through the log-PSD at the peak bin and its neighbours.

    Zero padding (``nfft = zero_pad * nperseg``) interpolates the spectrum so the parabola
    is fitted on a fine grid; the estimate's bias is then far below a bin of the raw segment.
    Peaks below ``min_hz`` are ignored: under a joint servo the modal coordinates also carry the
    slow, non-oscillatory settling of the integrator, which is not a vibration.
    """
    x = np.asarray(signals, float)
    if x.ndim == 1:
        x = x[:, None]
    x = x - x.mean(axis=0)
    std = x.std(axis=0)
    x = x[:, std > 0] / std[std > 0]
    nper = min(len(x), int(round(nperseg_s * fs)))
    f, P = welch(x, fs=fs, window="hann", nperseg=nper, nfft=zero_pad * nper, axis=0, detrend=detrend)
    P = P.sum(axis=1)
    lo = max(1, int(np.searchsorted(f, min_hz)))
    k = int(np.argmax(P[lo:]) + lo)
    if 1 <= k < len(P) - 1:
        a, b, c = np.log(P[k - 1 : k + 2])
        d = 0.5 * (a - c) / (a - 2 * b + c)
        peak = f[k] + d * (f[1] - f[0])
    else:
        peak = f[k]
    return Spectrum(f, P, float(peak))
