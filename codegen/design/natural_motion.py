"""Natural-motion frequency (paper sec. 2.3, 3.3.1): PSD of the residual vibration after a w_A-only move."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    f, P = welch_hann(x, fs, nper, zero_pad * nper, detrend)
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


def welch_hann(x: np.ndarray, fs: float, nperseg: int, nfft: int, detrend: str = "constant") -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.welch(x, fs, window="hann", nperseg, nfft=nfft, axis=0, detrend=detrend)`` for
    ``x`` of shape (samples, channels), to the bit: the operations of scipy 1.17's path (the periodic
    Hann window of ``_general_cosine_impl``, ``ShortTimeFFT`` with PSD scaling, half-overlapping
    slices of the zero-padded signal, each detrended and transformed, the one-sided doubling, the
    mean over slices), in its order and on arrays of its layout. Importing scipy.signal for this one
    function cost every design 0.5-0.7 s of its start; tests/test_natural_motion_welch.py compares the
    two on generated signals."""
    if detrend not in ("constant", "linear", False):
        raise ValueError(f"welch_hann: detrend must be 'constant', 'linear' or False, got {detrend!r}")
    x = np.asarray(x)
    n = x.shape[0]
    if not 1 <= nperseg <= n or nfft < nperseg:
        raise ValueError(f"welch_hann: need 1 <= nperseg ({nperseg}) <= samples ({n}) and nfft ({nfft}) >= nperseg")
    # window: scipy.signal.windows.hann(nperseg, sym=False)
    if nperseg <= 1:
        win = np.ones(nperseg, dtype=np.float64)
    else:
        a = np.asarray([0.5, 1.0 - 0.5], dtype=np.float64)
        fac = np.linspace(-np.pi, np.pi, nperseg + 1, dtype=np.float64)
        w = np.zeros(nperseg + 1, dtype=np.float64)
        for k in range(a.shape[0]):
            w += a[k] * np.cos(k * fac)
        win = w[:-1]
    noverlap = nperseg // 2
    hop = nperseg - noverlap
    T = 1 / fs
    # ShortTimeFFT.scale_to("psd"): Python's sum (sequential, not numpy's pairwise) of the squares
    win = win * (1 / np.sqrt(sum(win**2) / T))
    # ShortTimeFFT.stft_detrend over axis 0, slices p0 = 0 .. p1 = (n - noverlap) // hop; with
    # k_offset = nperseg // 2 the first slice starts at sample 0, and the last may reach past the end
    xm = np.moveaxis(x, 0, -1)
    p1 = (n - noverlap) // hop
    n1 = p1 * hop
    k1 = n1 + nperseg
    pad = [(0, 0)] * (xm.ndim - 1) + [(0, max(k1 - n, 0))]
    x1 = np.pad(xm[..., :min(k1, n)], pad, mode="constant", constant_values=(0, 0))
    f_pts = nfft // 2 + 1
    S = np.zeros(xm.shape[:-1] + (f_pts, p1), dtype=complex)
    for p_, k_ in enumerate(range(0, n1, hop)):
        x_ = x1[..., k_:k_ + nperseg]
        if detrend == "constant":
            x_ = x_ - np.mean(x_, -1, keepdims=True)
        elif detrend == "linear":
            x_ = _detrend_linear(x_)
        S[..., :, p_] = np.fft.rfft(x_ * win, n=nfft, axis=-1)
    if xm.ndim > 1:
        S = np.moveaxis(S, -2, 0)
    P = S.real**2 + S.imag**2
    # csd: the one-sided doubling along the frequency axis, then the mean over slices
    P = np.moveaxis(P, 0, -1)
    P[..., 1:-1 if nfft % 2 == 0 else None] *= 2
    P = np.moveaxis(P, -1, 0)
    if P.shape[-1] > 1:
        P = P.mean(axis=-1)
    else:
        P = np.reshape(P, P.shape[:-1])
    P = P.astype(np.result_type(x, np.complex64)).real
    return np.fft.rfftfreq(nfft, T), P


def _detrend_linear(data: np.ndarray) -> np.ndarray:
    """``scipy.signal.detrend(data, axis=-1, type="linear")`` (one piece, no break points), to the
    bit: the least-squares line by scipy.linalg.lstsq on scipy's design matrix, subtracted."""
    from scipy import linalg      # already loaded by the design (zero dynamics); scipy.signal is not
    dtype = data.dtype.char if data.dtype.char in "dfDF" else "d"
    N = data.shape[-1]
    newdata = np.moveaxis(data, -1, 0)
    shape = newdata.shape
    newdata = newdata.reshape(N, -1).astype(dtype)       # a copy, as scipy's
    A = np.ones((N, 2), dtype)
    A[:, 0] = np.arange(1, N + 1, dtype=dtype) / N
    coef = linalg.lstsq(A, newdata)[0]
    return np.moveaxis((newdata - A @ coef).reshape(shape), 0, -1)
