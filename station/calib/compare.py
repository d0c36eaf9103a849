"""Host-versus-unit comparison within combined uncertainty."""

from __future__ import annotations

import numpy as np

from .model import Estimate


def agreement(
    host: Estimate,
    unit_value: np.ndarray | float,
    unit_sigma: np.ndarray | float | None = None,
    k: float = 4.0,
) -> tuple[bool, np.ndarray]:
    """ok = all |host - unit| <= k * sqrt(sigma_host^2 + sigma_unit^2); z = that ratio, element-wise.

    unit_sigma None means the unit reports no uncertainty (treated as 0). Where the combined sigma is 0, z is
    0 for an exact match and inf otherwise, so a zero-sigma comparison demands bit-equal values.
    """
    uv = np.asarray(unit_value, dtype=float)
    us = np.zeros_like(uv) if unit_sigma is None else np.asarray(unit_sigma, dtype=float)
    if uv.shape != host.value.shape:
        raise ValueError(f"unit value shape {uv.shape} != host shape {host.value.shape}")
    diff = np.abs(host.value - uv)
    comb = np.hypot(host.sigma, us)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(comb > 0, diff / comb, np.where(diff == 0, 0.0, np.inf))
    ok = bool(np.all(np.isfinite(z)) and np.all(z <= k))
    return ok, z
