"""Score calibration: the detector's confidence as the probability that a detection is right.

A centre-heatmap detector's peak values rank detections well but are not probabilities (its
targets are Gaussian bumps, not 0/1), while the paper's confidence threshold (Table 1) was set
for a detector whose scores are. Platt scaling maps a peak's logit ``z`` to ``sigmoid(a z + b)``,
with ``a`` and ``b`` fitted by logistic regression on the validation split's detections (true
positive or not, at IoU 0.5). The map is monotone, so AP and the ranking do not change; only the
meaning of the threshold does.
"""

from __future__ import annotations

import numpy as np

IDENTITY = (1.0, 0.0)


def logit(p: np.ndarray) -> np.ndarray:
    """``log(p / (1 - p))`` with ``p`` clipped away from 0 and 1, float64."""
    p = np.clip(np.asarray(p, np.float64), 1e-6, 1 - 1e-6)
    return np.log(p / (1 - p))


def fit_platt(scores: np.ndarray, is_tp: np.ndarray, iterations: int = 50) -> tuple[float, float]:
    """``(a, b)`` maximising the likelihood of ``is_tp`` (N,) bool under
    ``sigmoid(a logit(scores) + b)``, by Newton's method (with a small ridge for stability).

    Needs both true and false positives among the N detections; raises ValueError otherwise.
    """
    z = logit(scores).reshape(-1)
    y = np.asarray(is_tp, np.float64).reshape(-1)
    if len(z) != len(y):
        raise ValueError(f"{len(z)} scores but {len(y)} outcomes")
    if y.min(initial=1.0) == y.max(initial=0.0):
        raise ValueError("calibration needs both true and false positives")
    x = np.stack([z, np.ones_like(z)], axis=1)
    w = np.array(IDENTITY)
    ridge = 1e-6 * np.eye(2)
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(x @ w)))
        grad = x.T @ (p - y)
        hess = (x * (p * (1 - p))[:, None]).T @ x + ridge
        step = np.linalg.solve(hess, grad)
        w = w - step
        if np.abs(step).max() < 1e-9:
            break
    return float(w[0]), float(w[1])


def apply_platt(scores: np.ndarray, ab: tuple[float, float]) -> np.ndarray:
    """Calibrated scores ``sigmoid(a logit(scores) + b)``, float32, same shape."""
    a, b = ab
    return (1.0 / (1.0 + np.exp(-(a * logit(scores) + b)))).astype(np.float32)
