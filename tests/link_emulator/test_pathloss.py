"""38.901 Table 7.4.1-1 path loss against values worked out by hand from the formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from link_emulator.channel import SCENARIOS, breakpoint_m, path_loss_db, shadow_sigma_db

FC = 3.5e9  # Hz
LG = math.log10


def _umi_by_hand(d_2d, los):
    """UMi-Street Canyon, h_BS = 10 m, h_UT = 1.5 m, fc = 3.5 GHz, written out."""
    h_bs, h_ut, fc_ghz = 10.0, 1.5, 3.5
    d_bp = 4 * (h_bs - 1.0) * (h_ut - 1.0) * 3.5e9 / 3.0e8  # = 210 m
    d3 = math.sqrt(d_2d**2 + (h_bs - h_ut) ** 2)
    if d_2d <= d_bp:
        pl_los = 32.4 + 21 * LG(d3) + 20 * LG(fc_ghz)
    else:
        pl_los = 32.4 + 40 * LG(d3) + 20 * LG(fc_ghz) - 9.5 * LG(d_bp**2 + (h_bs - h_ut) ** 2)
    if los:
        return d3, pl_los
    pl_nlos = 35.3 * LG(d3) + 22.4 + 21.3 * LG(fc_ghz) - 0.3 * (h_ut - 1.5)
    return d3, max(pl_los, pl_nlos)


@pytest.mark.parametrize(
    "d_2d, los, expected",
    [
        (100.0, True, 85.314),  # 32.4 + 21 log10(100.36) + 20 log10(3.5) = 32.4 + 42.033 + 10.881
        (800.0, True, 115.277),  # 32.4 + 40 log10(800.05) + 10.881 - 9.5 log10(210^2 + 8.5^2) = 32.4+116.125+10.881-44.129
        (100.0, False, 104.644),  # 35.3 log10(100.36) + 22.4 + 21.3 log10(3.5) = 70.655 + 22.4 + 11.589
        (800.0, False, 136.469),  # 35.3 log10(800.05) + 22.4 + 11.589 (> LOS 115.28)
    ],
)
def test_umi_against_hand_values(d_2d, los, expected):
    d3, by_hand = _umi_by_hand(d_2d, los)
    ours = float(path_loss_db("UMi-StreetCanyon", d3, FC, 10.0, 1.5, los))
    assert ours == pytest.approx(by_hand, abs=1e-9)
    assert ours == pytest.approx(expected, abs=0.01)


def test_umi_breakpoint_is_210_m_and_pieces_meet():
    assert float(breakpoint_m("UMi-StreetCanyon", FC, 10.0, 1.5)) == pytest.approx(210.0)
    d3 = np.hypot([209.999, 210.001], 8.5)
    pl = path_loss_db("UMi-StreetCanyon", d3, FC, 10.0, 1.5, True)
    assert abs(pl[1] - pl[0]) < 0.1  # PL1(d'_BP) ~= PL2(d'_BP)


@pytest.mark.parametrize(
    "scenario, d3, los, expected",
    [
        # LOS: 31.84 + 21.50 log10(d) + 19.00 log10(3.5) (all InF sub-scenarios)
        ("InF-DH", 10.0, True, 31.84 + 21.5 + 19 * LG(3.5)),  # 63.677
        ("InF-DH", 100.0, True, 31.84 + 43.0 + 19 * LG(3.5)),  # 85.177
        # DH NLOS: max(PL_LOS, 33.63 + 21.9 log10(d) + 20 log10(3.5))
        ("InF-DH", 10.0, False, 33.63 + 21.9 + 20 * LG(3.5)),  # 66.411
        ("InF-DH", 300.0, False, 33.63 + 21.9 * LG(300) + 20 * LG(3.5)),  # 98.759
        ("InF-SL", 100.0, False, 33.0 + 51.0 + 20 * LG(3.5)),  # 94.881
        ("InF-SH", 100.0, False, 32.4 + 46.0 + 20 * LG(3.5)),  # 89.281
        ("InF-DL", 100.0, False, 18.6 + 71.4 + 20 * LG(3.5)),  # 100.881
        # DL NLOS at 2 m: 35.7 log10 term small -> max with InF-SL wins
        ("InF-DL", 2.0, False, 33.0 + 25.5 * LG(2.0) + 20 * LG(3.5)),
        # below 1 m the table is invalid: held at the 1 m value
        ("InF-DH", 0.2, True, 31.84 + 19 * LG(3.5)),
    ],
)
def test_inf_against_hand_values(scenario, d3, los, expected):
    assert float(path_loss_db(scenario, d3, FC, 8.0, 1.5, los)) == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_nlos_never_below_los_and_grows_with_distance(scenario):
    h_bs = {"UMa": 25.0, "RMa": 35.0}.get(scenario, 8.0)
    d3 = np.hypot(np.geomspace(12.0, 590.0, 60), h_bs - 1.5)
    pl_los = path_loss_db(scenario, d3, FC, h_bs, 1.5, True)
    pl_nlos = path_loss_db(scenario, d3, FC, h_bs, 1.5, False)
    assert np.all(pl_nlos >= pl_los - 1e-12)
    assert np.all(np.diff(pl_los) > 0) and np.all(np.diff(pl_nlos) > 0)


def test_vectorised_broadcast_and_los_mask():
    d3 = np.array([[10.0, 50.0], [100.0, 400.0]])
    los = np.array([[True, False], [False, True]])
    pl = path_loss_db("InF-DH", d3, FC, 8.0, 10.0, los)
    assert pl.shape == (2, 2)
    for i in range(2):
        for j in range(2):
            assert pl[i, j] == pytest.approx(float(path_loss_db("InF-DH", d3[i, j], FC, 8.0, 10.0, los[i, j])))


def test_umi_short_distance_clamped_to_10_m_ground_distance():
    near = path_loss_db("UMi-StreetCanyon", np.hypot(3.0, 8.5), FC, 10.0, 1.5, True)
    at10 = path_loss_db("UMi-StreetCanyon", np.hypot(10.0, 8.5), FC, 10.0, 1.5, True)
    assert float(near) == pytest.approx(float(at10))


@pytest.mark.parametrize("scenario, los, sigma", [("InF-DH", True, 4.3), ("InF-DH", False, 4.0), ("UMi-StreetCanyon", False, 7.82), ("InF-DL", False, 7.2)])
def test_shadow_sigma(scenario, los, sigma):
    assert float(shadow_sigma_db(scenario, los)) == sigma


def test_unknown_scenario_is_one_line_error():
    with pytest.raises(ValueError, match="unknown 3GPP scenario 'InF-XX'"):
        path_loss_db("InF-XX", 10.0, FC, 8.0, 1.5, True)
