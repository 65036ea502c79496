"""Error norms of T_hat - T per component, as the paper reports them: un-normalised sums over the grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NORMS = ("L1", "L2", "Linf")


def error_norms(estimate: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """{"T1_L1": ..., "T1_L2": ..., "T1_Linf": ..., "T2_L1": ...}: L1 = sum |e|, L2 = sqrt(sum e^2), Linf = max |e|."""
    estimate = np.asarray(estimate, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if estimate.shape != reference.shape:
        raise ValueError(f"estimate shape {estimate.shape} differs from reference shape {reference.shape}")
    error = np.abs(estimate - reference)
    out: dict[str, float] = {}
    for j in range(error.shape[1]):
        column = error[:, j]
        out[f"T{j + 1}_L1"] = float(column.sum())
        out[f"T{j + 1}_L2"] = float(np.sqrt(np.sum(column**2)))
        out[f"T{j + 1}_Linf"] = float(column.max())
    return out


def metric_names(n: int) -> list[str]:
    return [f"T{j + 1}_{norm}" for j in range(n) for norm in NORMS]


@dataclass(frozen=True)
class Summary:
    """How the tables report a metric over repeats: median and 5th/95th percentiles of its finite values."""

    median: float
    p5: float
    p95: float
    count: int

    @classmethod
    def of(cls, values) -> Summary:
        """Over the finite entries of ``values`` (NaN statistics and count 0 when there is none)."""
        finite = np.asarray(values, dtype=np.float64)
        finite = finite[np.isfinite(finite)]
        if not len(finite):
            return cls(float("nan"), float("nan"), float("nan"), 0)
        p5, median, p95 = np.percentile(finite, [5, 50, 95])
        return cls(float(median), float(p5), float(p95), int(len(finite)))
