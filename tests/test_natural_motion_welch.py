"""codegen.design.natural_motion.welch_hann is scipy.signal.welch (Hann window, axis 0) to the bit,
on generated signals: lengths, channel counts, segment lengths (odd and even), zero padding, rates
and every detrend the design uses; bad arguments are refused by name."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import welch

from codegen.design.natural_motion import peak_frequency, welch_hann


@pytest.mark.parametrize("detrend", ["constant", "linear", False])
@pytest.mark.parametrize("seed", range(8))
def test_welch_hann_is_scipys_welch_to_the_bit(seed, detrend):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(40, 12000))
    ch = int(rng.integers(1, 7))
    nper = int(rng.integers(2, n + 1))
    zp = int(rng.choice([1, 3, 16]))
    fs = float(rng.choice([333.3, 500.0, 2000.0]))
    t = np.arange(n) / fs
    x = (rng.normal(size=(n, ch)) * rng.uniform(0.1, 10.0, ch) + rng.normal(size=ch)
         + np.outer(t, rng.normal(size=ch)) + np.sin(2 * np.pi * rng.uniform(0.5, 20.0) * t)[:, None])
    f1, P1 = welch(x, fs=fs, window="hann", nperseg=nper, nfft=zp * nper, axis=0, detrend=detrend)
    f2, P2 = welch_hann(x, fs, nper, zp * nper, detrend)
    assert f1.tobytes() == f2.tobytes()
    assert P1.shape == P2.shape and P1.dtype == P2.dtype and P1.tobytes() == P2.tobytes()


def test_the_peak_frequency_is_found_on_a_known_tone():
    fs, f0 = 200.0, 3.37
    t = np.arange(int(40 * fs)) / fs
    x = np.stack([np.sin(2 * np.pi * f0 * t + 0.3), 0.2 * np.cos(2 * np.pi * f0 * t) + 1e-3 * t], axis=1)
    for det in ("constant", "linear"):
        assert peak_frequency(x, fs, detrend=det).peak_hz == pytest.approx(f0, abs=2e-3)


@pytest.mark.parametrize("kw,needle", [({"detrend": "quadratic"}, "detrend must be"),
                                       ({"nperseg": 0}, "nperseg"), ({"nperseg": 101}, "nperseg"),
                                       ({"nfft": 10}, "nfft")])
def test_bad_arguments_are_refused_by_name(kw, needle):
    args = {"x": np.zeros((100, 2)), "fs": 100.0, "nperseg": 50, "nfft": 100, "detrend": "constant"} | kw
    with pytest.raises(ValueError, match=needle):
        welch_hann(**args)
