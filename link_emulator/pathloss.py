"""3GPP TR 38.901 (v17/v18) Table 7.4.1-1 path loss and shadow-fading sigma, vectorised.

All functions are pure numpy: ``d_3d_m``, ``h_ut_m`` and ``los`` broadcast against each other.
Frequencies in the formulas are in GHz (``fc_ghz = fc_hz / 1e9``) as in the table.

Validity ranges (Table 7.4.1-1): below the minimum distance the path loss is held at
its value at the minimum distance (d_2D clamped up for UMi/UMa/RMa, d_3D for InF);
above the maximum distance the formula is extrapolated unchanged.
"""

from __future__ import annotations

import numpy as np

C_BP_M_PER_S = 3.0e8  # Note 1: c = 3.0e8 m/s

SCENARIOS = ("UMi-StreetCanyon", "UMa", "RMa", "InF-SL", "InF-DL", "InF-SH", "InF-DH", "InF-HH")

# Shadow-fading standard deviation sigma_SF in dB, Table 7.4.1-1: (LOS, NLOS).
SIGMA_SF_DB = {
    "UMi-StreetCanyon": (4.0, 7.82),
    "UMa": (4.0, 6.0),
    "RMa": (4.0, 8.0),  # RMa LOS: 4 dB before the breakpoint, 6 dB after (see shadow_sigma_db)
    "InF-SL": (4.3, 5.7),
    "InF-DL": (4.3, 7.2),
    "InF-SH": (4.3, 5.9),
    "InF-DH": (4.3, 4.0),
    "InF-HH": (4.3, 4.3),
}

# Shadow-fading correlation distance in metres, Table 7.5-6 (LOS, NLOS).
SF_CORR_DISTANCE_M = {
    "UMi-StreetCanyon": (10.0, 13.0),
    "UMa": (37.0, 50.0),
    "RMa": (37.0, 120.0),
    "InF-SL": (10.0, 10.0),
    "InF-DL": (10.0, 10.0),
    "InF-SH": (10.0, 10.0),
    "InF-DH": (10.0, 10.0),
    "InF-HH": (10.0, 10.0),
}

# RMa defaults of Table 7.4.1-1: average building height h and street width W.
RMA_H_M = 5.0
RMA_W_M = 20.0
# Effective environment height h_E of Note 1 (UMi always 1 m; UMa 1 m with probability
# 1/(1+C(d_2D, h_UT)), taken here as the deterministic 1 m for a reproducible map).
H_E_M = 1.0


def _check_scenario(scenario: str) -> None:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown 3GPP scenario {scenario!r}; expected one of {', '.join(SCENARIOS)}")


def d_2d_from_3d(d_3d_m, h_bs_m, h_ut_m) -> np.ndarray:
    """Ground distance from the 3D distance and the two antenna heights."""
    dh = np.asarray(h_bs_m, dtype=float) - np.asarray(h_ut_m, dtype=float)
    return np.sqrt(np.maximum(np.asarray(d_3d_m, dtype=float) ** 2 - dh**2, 0.0))


def breakpoint_m(scenario: str, fc_hz: float, h_bs_m, h_ut_m) -> np.ndarray:
    """Breakpoint distance: d'_BP = 4 h'_BS h'_UT fc / c (UMi, UMa; h' = h - h_E) or
    d_BP = 2 pi h_BS h_UT fc / c (RMa), with c = 3e8 m/s and fc in Hz (Notes 1 and 5)."""
    h_bs = np.asarray(h_bs_m, dtype=float)
    h_ut = np.asarray(h_ut_m, dtype=float)
    if scenario == "RMa":
        return 2.0 * np.pi * h_bs * h_ut * fc_hz / C_BP_M_PER_S
    if scenario in ("UMi-StreetCanyon", "UMa"):
        return 4.0 * (h_bs - H_E_M) * (h_ut - H_E_M) * fc_hz / C_BP_M_PER_S
    raise ValueError(f"scenario {scenario!r} has no breakpoint")


def _umx_los(a: float, b: float, c_bp: float, d2, d3, fc_ghz, h_bs, h_ut, dbp):
    """UMi/UMa LOS: PL1 = a + b log d3 + 20 log fc before d'_BP, PL2 after."""
    pl1 = a + b * np.log10(d3) + 20.0 * np.log10(fc_ghz)
    pl2 = a + 40.0 * np.log10(d3) + 20.0 * np.log10(fc_ghz) - c_bp * np.log10(dbp**2 + (h_bs - h_ut) ** 2)
    return np.where(d2 <= dbp, pl1, pl2)


def _rma_los(d2, d3, fc_ghz, h_bs, h_ut, dbp):
    h = RMA_H_M

    def pl1(d):
        return (
            20.0 * np.log10(40.0 * np.pi * d * fc_ghz / 3.0)
            + min(0.03 * h**1.72, 10.0) * np.log10(d)
            - min(0.044 * h**1.72, 14.77)
            + 0.002 * np.log10(h) * d
        )

    d3_bp = np.sqrt(dbp**2 + (h_bs - h_ut) ** 2)
    return np.where(d2 <= dbp, pl1(d3), pl1(d3_bp) + 40.0 * np.log10(d3 / d3_bp))


def _inf_los(d3, fc_ghz):
    return 31.84 + 21.50 * np.log10(d3) + 19.00 * np.log10(fc_ghz)


def _inf_nlos(scenario: str, d3, fc_ghz):
    lf = 20.0 * np.log10(fc_ghz)
    los = _inf_los(d3, fc_ghz)
    if scenario == "InF-SL":
        return np.maximum(33.0 + 25.5 * np.log10(d3) + lf, los)
    if scenario == "InF-DL":
        sl = 33.0 + 25.5 * np.log10(d3) + lf
        return np.maximum(np.maximum(18.6 + 35.7 * np.log10(d3) + lf, los), sl)
    if scenario == "InF-SH":
        return np.maximum(32.4 + 23.0 * np.log10(d3) + lf, los)
    if scenario == "InF-DH":
        return np.maximum(33.63 + 21.9 * np.log10(d3) + lf, los)
    return los  # InF-HH: always LOS (Table 7.4.2-1); no NLOS formula exists


def path_loss_db(scenario: str, d_3d_m, fc_hz: float, h_bs_m, h_ut_m, los) -> np.ndarray:
    """3GPP TR 38.901 Table 7.4.1-1 path loss in dB (no shadowing).

    ``los`` is a bool array (True = LOS). NLOS is ``max(PL_LOS, PL'_NLOS)`` as the table
    says (InF-DL additionally ``max`` with InF-SL). ``fc_hz`` scalar in Hz.
    """
    _check_scenario(scenario)
    fc_ghz = float(fc_hz) / 1e9
    d3, h_bs, h_ut, los_b = np.broadcast_arrays(
        np.asarray(d_3d_m, dtype=float),
        np.asarray(h_bs_m, dtype=float),
        np.asarray(h_ut_m, dtype=float),
        np.asarray(los, dtype=bool),
    )
    if scenario.startswith("InF"):
        d3c = np.maximum(d3, 1.0)  # valid 1 m <= d_3D <= 600 m
        return np.where(los_b, _inf_los(d3c, fc_ghz), _inf_nlos(scenario, d3c, fc_ghz))
    d2 = np.maximum(d_2d_from_3d(d3, h_bs, h_ut), 10.0)  # valid from d_2D = 10 m
    d3c = np.sqrt(d2**2 + (h_bs - h_ut) ** 2)
    dbp = breakpoint_m(scenario, fc_hz, h_bs, h_ut)
    if scenario == "UMi-StreetCanyon":
        pl_los = _umx_los(32.4, 21.0, 9.5, d2, d3c, fc_ghz, h_bs, h_ut, dbp)
        pl_nlos = 35.3 * np.log10(d3c) + 22.4 + 21.3 * np.log10(fc_ghz) - 0.3 * (h_ut - 1.5)
    elif scenario == "UMa":
        pl_los = _umx_los(28.0, 22.0, 9.0, d2, d3c, fc_ghz, h_bs, h_ut, dbp)
        pl_nlos = 13.54 + 39.08 * np.log10(d3c) + 20.0 * np.log10(fc_ghz) - 0.6 * (h_ut - 1.5)
    else:  # RMa
        pl_los = _rma_los(d2, d3c, fc_ghz, h_bs, h_ut, dbp)
        w, h = RMA_W_M, RMA_H_M
        pl_nlos = (
            161.04
            - 7.1 * np.log10(w)
            + 7.5 * np.log10(h)
            - (24.37 - 3.7 * (h / h_bs) ** 2) * np.log10(h_bs)
            + (43.42 - 3.1 * np.log10(h_bs)) * (np.log10(d3c) - 3.0)
            + 20.0 * np.log10(fc_ghz)
            - (3.2 * np.log10(11.75 * h_ut) ** 2 - 4.97)
        )
    return np.where(los_b, pl_los, np.maximum(pl_los, pl_nlos))


def shadow_sigma_db(scenario: str, los, d_2d_m=None, fc_hz: float | None = None, h_bs_m=None, h_ut_m=None) -> np.ndarray:
    """Shadow-fading sigma_SF (dB) of Table 7.4.1-1 for each LOS flag.

    RMa LOS is 4 dB before and 6 dB after the breakpoint; without the geometry 4 dB.
    """
    _check_scenario(scenario)
    los_b = np.asarray(los, dtype=bool)
    s_los, s_nlos = SIGMA_SF_DB[scenario]
    sigma = np.where(los_b, s_los, s_nlos)
    if scenario == "RMa" and d_2d_m is not None and fc_hz is not None:
        dbp = breakpoint_m("RMa", fc_hz, h_bs_m, h_ut_m)
        sigma = np.where(los_b & (np.asarray(d_2d_m) > dbp), 6.0, sigma)
    return sigma.astype(float)
