"""Compact wire forms of the map layers.

The semantic-support layer (float32 in [0, 1]) travels as uint8 levels ``q = round(255 M)``:
four times smaller, and the round trip ``dequantise_semantic(quantise_semantic(M))`` is within
``SEMANTIC_QUANT_ERROR = 1 / 510`` of M for every cell. Support below that bound reads back as 0,
which would hide weakly active cells; pass ``active_threshold`` to keep every cell above it at
level 1 or more (its error then stays below ``1 / 255``), so active-cell counts survive the trip.
"""

from __future__ import annotations

import numpy as np

SEMANTIC_LEVELS = 255
SEMANTIC_QUANT_ERROR = 0.5 / SEMANTIC_LEVELS


def quantise_semantic(m: np.ndarray, active_threshold: float | None = None) -> np.ndarray:
    """Support ``(rows, cols)`` float in [0, 1] -> uint8 levels (values outside are clipped;
    NaN is an error)."""
    a = np.asarray(m, dtype=np.float32)
    if active_threshold is not None and not active_threshold >= 0.0:
        return _quantise_dense(a, active_threshold)  # zero support would be raised to level 1
    # Support is zero but near a few doorways: quantise only the non-zero cells (NaN among
    # them), elementwise as the whole grid would be; a zero cell reads level 0 either way.
    nz = np.flatnonzero(a != 0.0)  # (np.flatnonzero of a float array is 10x slower)
    if nz.size > a.size // 16:  # gathering most of the grid costs more than the whole
        return _quantise_dense(a, active_threshold)
    q = np.zeros(a.shape, dtype=np.uint8)
    if nz.size:
        q.reshape(-1)[nz] = _quantise_dense(a.reshape(-1)[nz], active_threshold)
    return q


def _quantise_dense(a: np.ndarray, active_threshold: float | None) -> np.ndarray:
    """:func:`quantise_semantic` of every cell of ``a`` (float32, any shape)."""
    if np.isnan(a).any():
        raise ValueError("semantic support contains NaN")
    q = np.rint(np.clip(a, 0.0, 1.0) * SEMANTIC_LEVELS).astype(np.uint8)
    if active_threshold is not None:
        q[(a > active_threshold) & (q == 0)] = 1
    return q


def dequantise_semantic(q: np.ndarray) -> np.ndarray:
    """uint8 levels ``(rows, cols)`` -> float32 support in [0, 1]."""
    a = np.asarray(q)
    if a.dtype != np.uint8:
        raise ValueError(f"quantised support must be uint8, got {a.dtype}")
    return a.astype(np.float32) / np.float32(SEMANTIC_LEVELS)
