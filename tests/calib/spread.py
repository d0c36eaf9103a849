"""Check a stated sigma against the empirical spread of the error over repeated seeds."""

import numpy as np

SEEDS = 200


def check_sigma(errors: np.ndarray, sigmas: np.ndarray, factor: float = 1.5, k: float = 4.0) -> np.ndarray:
    """errors/sigmas: (seeds, ...). Every error within k sigma; std(error) / rms(sigma) within [1/f, f]."""
    errors, sigmas = np.asarray(errors), np.asarray(sigmas)
    assert np.all(np.abs(errors) <= k * sigmas), np.max(np.abs(errors) / sigmas)
    ratio = errors.std(axis=0) / np.sqrt(np.mean(sigmas**2, axis=0))
    assert np.all((ratio > 1 / factor) & (ratio < factor)), ratio
    return ratio
