"""Spatially correlated log-normal shadowing: a unit-variance Gaussian field on the grid.

The field has the exponential autocorrelation exp(-d / d_corr) of TR 38.901 Sec. 7.6.3.1 /
Table 7.5-6 (d_corr = "SF correlation distance"). It is made by spectral filtering of
white Gaussian noise with numpy.fft on a zero-padded (non-wrapping) grid: the filter is
the square root of the FFT of the target covariance, so the field's variance is 1.
Multiply by sigma_SF (dB) to get the shadow fading.
"""

from __future__ import annotations

import numpy as np


def correlated_field(shape: tuple[int, int], resolution_m: float, corr_m: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance Gaussian field (H, W) with correlation exp(-d/corr_m), drawn from ``rng``."""
    h, w = (int(v) for v in shape)
    if corr_m <= 0 or resolution_m <= 0:
        raise ValueError("corr_m and resolution_m must be positive")
    pad = int(np.ceil(5.0 * corr_m / resolution_m))
    ph, pw = h + pad, w + pad
    iy = np.minimum(np.arange(ph), ph - np.arange(ph))[:, None]
    ix = np.minimum(np.arange(pw), pw - np.arange(pw))[None, :]
    cov = np.exp(-np.hypot(iy, ix) * resolution_m / corr_m)
    psd = np.maximum(np.fft.rfft2(cov).real, 0.0)
    white = rng.standard_normal((ph, pw))
    field = np.fft.irfft2(np.sqrt(psd) * np.fft.rfft2(white), s=(ph, pw))
    return field[:h, :w]
