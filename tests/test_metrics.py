"""Key figures of a run (cosim.metrics)."""
import numpy as np
import pytest

from cosim.metrics import periodic_learning_bound, residual_split


def test_residual_split_separates_what_repeats_and_the_bands():
    # 4 cycles of 6 s at 1 ms: a periodic part (2 Hz, amplitude 0.3, and 12 Hz, 0.1) and a
    # part that does not repeat (30 + 1/12 Hz, 0.05: half a period more per cycle, so it flips
    # sign from cycle to cycle and its mean over 4 cycles is 0); every frequency is on an FFT
    # bin, so both splits are exact up to rounding
    dt, n = 0.001, 6000
    t = np.arange(4 * n) * dt
    y = (7.0 + 0.3 * np.sin(2 * np.pi * 2 * t) + 0.1 * np.sin(2 * np.pi * 12 * t)
         + 0.05 * np.sin(2 * np.pi * (30 + 1 / 12) * t))
    s = residual_split(y, n, dt)
    tol = 1e-12   # rounding of sums over 24000 samples of O(1)
    assert s["periodic_Nm"] == pytest.approx(np.hypot(0.3, 0.1) / np.sqrt(2), abs=tol)
    assert s["non_periodic_Nm"] == pytest.approx(0.05 / np.sqrt(2), abs=tol)
    b = s["band_rms_Nm"]
    assert b["0-3 Hz"] == pytest.approx(0.3 / np.sqrt(2), abs=tol)
    assert b["3-8 Hz"] == pytest.approx(0.0, abs=tol)
    assert b["8-20 Hz"] == pytest.approx(0.1 / np.sqrt(2), abs=tol)
    assert b["20-inf Hz"] == pytest.approx(0.05 / np.sqrt(2), abs=tol)
    assert np.hypot.reduce(list(b.values())) == pytest.approx(s["std_Nm"], abs=tol)
    assert np.hypot(s["periodic_Nm"], s["non_periodic_Nm"]) == pytest.approx(s["std_Nm"], abs=tol)


def test_residual_split_refuses_partial_cycles():
    with pytest.raises(ValueError, match="not whole cycles of 6000"):
        residual_split(np.zeros(9000), 6000, 0.001)


def test_periodic_learning_bound_is_the_noise_averaged_over_the_periods_seen():
    # period 1 s at 10 ms; disturbance: one strong line (2 Hz, 1.0) and one weak one (5 Hz, 0.01);
    # noise: lines at 2, 5 and 30 Hz (0.1 each, constant over periods), so its line powers are exact
    dt, P = 0.01, 100
    t = np.arange(P) * dt
    d = np.sin(2 * np.pi * 2 * t) + 0.01 * np.cos(2 * np.pi * 5 * t)
    tt = np.arange(4 * P) * dt
    noise = 0.1 * (np.sin(2 * np.pi * 2 * tt + 1) + np.sin(2 * np.pi * 5 * tt) + np.sin(2 * np.pi * 30 * tt))
    b = periodic_learning_bound(d, noise, dt, [1, 4], band_hz=(0.0, 20.0))
    N = 0.1 ** 2 / 2                      # each noise line's power; the 30 Hz line is outside the band
    tol = 1e-12                           # rounding of the DFTs
    assert b["noise_per_period_Nm"] == pytest.approx(np.sqrt(2 * N), abs=tol)
    assert b["unbiased_Nm"] == pytest.approx([np.sqrt(2 * N), np.sqrt(2 * N / 4)], abs=tol)
    D = np.array([0.5, 0.01 ** 2 / 2])    # the disturbance's line powers
    wiener = [np.sqrt(np.sum(D * (N / n) / (D + N / n))) for n in (1, 4)]
    assert b["wiener_Nm"] == pytest.approx(wiener, abs=tol)
    # knowing the weak line's power, it is better left alone (error 0.01^2/2) than learnt (N/n)
    assert b["wiener_Nm"][0] < b["unbiased_Nm"][0]
    with pytest.raises(ValueError, match="periods_seen must be >= 1"):
        periodic_learning_bound(d, noise, dt, [0])
