"""Key figures of a run (cosim.metrics)."""
import numpy as np
import pytest

from cosim.metrics import residual_split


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
