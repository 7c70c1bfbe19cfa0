"""Fit figures of a model on a data set: fit = 100 (1 - |y - y_hat| / |y - mean(y)|)."""
from __future__ import annotations

import time

import numpy as np

from .data import IOData


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    y, y_hat = np.asarray(y, float), np.asarray(y_hat, float)
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / np.linalg.norm(y - y.mean(axis=0))))


def validation_figures(model, data: IOData, horizon_s: float = 0.5) -> dict:
    """fit_1step, fit_horizon (horizon_s ahead), fit_freerun in percent (first output if
    several, plus per-output lists), and the free-run simulation time."""
    steps = max(1, round(horizon_s / model.dt))
    out = {"horizon_s": steps * model.dt, "horizon_steps": steps, "samples": data.n}
    k1, y1 = model.predict(data, 1)
    kh, yh = model.predict(data, steps)
    t0 = time.perf_counter()
    kf, yf = model.free_run(data)
    out["freerun_time_s"] = time.perf_counter() - t0
    per = lambda k, yhat: [fit_percent(data.y[k, j], yhat[:, j]) for j in range(data.y.shape[1])]
    out["fit_1step_per_output"], out["fit_horizon_per_output"] = per(k1, y1), per(kh, yh)
    out["fit_freerun_per_output"] = per(kf, yf)
    for key in ("fit_1step", "fit_horizon", "fit_freerun"):
        out[key] = out[f"{key}_per_output"][0]
    out["_series"] = {"1step": (k1, y1), "horizon": (kh, yh), "freerun": (kf, yf)}
    return out
