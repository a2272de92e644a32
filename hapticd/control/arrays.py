"""Two numpy helpers of the batch forms: a one-tick shift and the per-sample clip."""

import numpy as np

__all__ = ["shifted", "clip"]


def shifted(a: np.ndarray, before: float) -> np.ndarray:
    """``a`` one sample later: ``before`` (the last sample of the previous block, or the
    reset value), then ``a[:-1]``."""
    out = np.empty_like(a)
    if len(a):
        out[0] = before
        out[1:] = a[:-1]
    return out


def clip(v: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """``hi if v > hi else (lo if v < lo else v)``, as the per-sample code clips (NaN and
    signed zeros included; np.clip does not promise that), and where it clipped."""
    above, below = v > hi, v < lo
    return np.where(above, hi, np.where(below, lo, v)), above | below
