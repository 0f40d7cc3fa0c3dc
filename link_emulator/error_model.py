"""SNR -> packet error rate: Gray-coded M-PSK/QAM over AWGN, independent bit errors.

BER (Proakis & Salehi, Digital Communications, 5th ed., Sec. 4.3; Goldsmith, Wireless
Communications, Table 6.1):
- BPSK / QPSK: BER = Q(sqrt(2 Eb/N0))
- square M-QAM (16qam): BER ~= 4/log2(M) (1 - 1/sqrt(M)) Q(sqrt(3 log2(M) Eb/N0 / (M - 1)))
with Eb/N0 = SNR / log2(M) (symbol rate = bandwidth, i.e. Nyquist signalling, so that
SNR = Es/N0). PER = 1 - (1 - BER)^(8 * packet_bytes), computed as -expm1(n log1p(-BER)).
Uncoded: a conservative stand-in for a low-power telemetry radio without FEC.
"""

from __future__ import annotations

import numpy as np

BITS_PER_SYMBOL = {"bpsk": 1, "qpsk": 2, "16qam": 4}


def erfc(x) -> np.ndarray:
    """Complementary error function, vectorised (Numerical Recipes erfcc, |rel. err| < 1.2e-7)."""
    x = np.asarray(x, dtype=float)
    z = np.abs(x)
    t = 1.0 / (1.0 + 0.5 * z)
    poly = -z * z - 1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (
        -0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))))))
    r = t * np.exp(poly)
    return np.where(x >= 0.0, r, 2.0 - r)


def q_function(x) -> np.ndarray:
    """Gaussian tail Q(x) = erfc(x / sqrt 2) / 2."""
    return 0.5 * erfc(np.asarray(x, dtype=float) / np.sqrt(2.0))


def ber_from_snr_db(snr_db, modulation: str = "qpsk") -> np.ndarray:
    """Bit error rate of Gray-coded ``modulation`` at SNR = Es/N0 (dB)."""
    if modulation not in BITS_PER_SYMBOL:
        raise ValueError(f"unknown modulation {modulation!r}; expected one of {', '.join(BITS_PER_SYMBOL)}")
    k = BITS_PER_SYMBOL[modulation]
    ebn0 = 10.0 ** (np.asarray(snr_db, dtype=float) / 10.0) / k
    if k <= 2:
        ber = q_function(np.sqrt(2.0 * ebn0))
    else:
        m = 2**k
        ber = 4.0 / k * (1.0 - 1.0 / np.sqrt(m)) * q_function(np.sqrt(3.0 * k * ebn0 / (m - 1)))
    return np.clip(ber, 0.0, 0.5)


def per_from_snr_db(snr_db, packet_bytes: int, modulation: str = "qpsk") -> np.ndarray:
    """Packet error rate in [0, 1] of a ``packet_bytes`` packet at SNR (dB)."""
    if packet_bytes <= 0:
        raise ValueError(f"packet_bytes must be positive, got {packet_bytes}")
    ber = ber_from_snr_db(snr_db, modulation)
    return np.clip(-np.expm1(8.0 * packet_bytes * np.log1p(-ber)), 0.0, 1.0)
