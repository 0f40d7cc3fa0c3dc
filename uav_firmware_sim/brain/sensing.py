"""The onboard distance sensor: d = ||p - X|| + U[-b, b] (metres, between cell centres)."""

from __future__ import annotations

import numpy as np

from missions.draws import for_purpose


def true_distance_m(cells: np.ndarray, leak_cell: np.ndarray, resolution_m: float) -> np.ndarray:
    """Euclidean distance in metres between cell centres (leading batch shape of ``cells``)."""
    diff = np.asarray(cells, dtype=float) - np.asarray(leak_cell, dtype=float)
    return np.hypot(diff[..., 0], diff[..., 1]) * float(resolution_m)


def measure_distance_m(cells, leak_cell, resolution_m: float, noise_m: float, rng: np.random.Generator,
                       true_m: np.ndarray | None = None) -> np.ndarray:
    """One noisy reading per agent: true distance plus uniform noise U[-noise_m, noise_m]
    (purpose "sensor" of keyed draws). ``true_m``: ``true_distance_m`` of these cells when the
    caller has it already (the batch engine's convergence test computed it)."""
    d = true_distance_m(cells, leak_cell, resolution_m) if true_m is None else true_m
    if noise_m > 0:
        d = d + for_purpose(rng, "sensor").uniform(-noise_m, noise_m, size=d.shape)
    return d
