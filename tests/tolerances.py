"""Tolerances for comparing two floating-point computations of the same quantity along different compiled paths
(another BLAS kernel, thread count, SIMD width, a JIT-compiled loop against scipy's C loop, a traced network).

Such paths sum in another order or fuse multiply-adds differently, so their results differ by rounding only: for a
sum of n products, each result lies within n eps sum|a_i b_i| of the exact value (Higham, *Accuracy and Stability of
Numerical Algorithms*, 2nd ed., sec. 3.1), so the two lie within twice that of each other. Anything larger is a bug.
"""
from __future__ import annotations

import numpy as np

FLOAT32_EPS = float(np.finfo(np.float32).eps)
FLOAT64_EPS = float(np.finfo(np.float64).eps)


def summation_bound(n_terms: int, abs_sum, dtype=np.float32):
    """Largest difference two evaluation orders of sums of `n_terms` products may show, element-wise: 2 n eps
    sum|a_i b_i| (`abs_sum`: that sum of magnitudes, a number or an array shaped like the results)."""
    return 2.0 * n_terms * float(np.finfo(dtype).eps) * np.asarray(abs_sum, dtype=np.float64)


def assert_within_rounding(actual, desired, bound, what: str = "") -> None:
    """Every |actual - desired| <= bound (element-wise), with the worst element named on failure."""
    a, d = np.asarray(actual, dtype=np.float64), np.asarray(desired, dtype=np.float64)
    excess = np.abs(a - d) - np.broadcast_to(np.asarray(bound, dtype=np.float64), a.shape)
    worst = int(np.argmax(excess))
    assert a.shape == d.shape and excess.flat[worst] <= 0.0, (
        f"{what}: {a.flat[worst]!r} vs {d.flat[worst]!r} at flat index {worst} differ by more than rounding "
        f"({np.broadcast_to(bound, a.shape).flat[worst]:.3g})")
