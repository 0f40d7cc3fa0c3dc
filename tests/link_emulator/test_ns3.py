"""Cross-check path_loss_db against ns-3's ThreeGpp*PropagationLossModel (optional extra ``ns3``).

ns-3.44 has UMi-StreetCanyon, UMa, RMa and InH-Office but no indoor-factory (InF)
model, so InF cannot be compared here; it is checked against hand computations in
test_pathloss.py.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from link_emulator.channel import path_loss_db

if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    import ns as ns3  # in CI (.ci/run installs the ns3 extra) a missing binding is a failure, never a skip
else:
    ns3 = pytest.importorskip("ns", reason="ns-3 Python bindings not installed (pip install -e '.[ns3]')")
ns = ns3.ns

MODELS = {
    "UMi-StreetCanyon": ("ThreeGppUmiStreetCanyonPropagationLossModel", 10.0, 1.5),
    "UMa": ("ThreeGppUmaPropagationLossModel", 25.0, 1.5),
    "RMa": ("ThreeGppRmaPropagationLossModel", 35.0, 1.5),
}


def _ns3_path_loss_db(scenario: str, d_2d_m: float, fc_hz: float, los: bool) -> float:
    cls, h_bs, h_ut = MODELS[scenario]
    model = ns.CreateObject[getattr(ns, cls)]()
    model.SetAttribute("Frequency", ns.DoubleValue(fc_hz))
    model.SetAttribute("ShadowingEnabled", ns.BooleanValue(False))
    cond = ns.CreateObject[ns.AlwaysLosChannelConditionModel]() if los else ns.CreateObject[ns.NeverLosChannelConditionModel]()
    model.SetChannelConditionModel(cond)
    a = ns.CreateObject[ns.ConstantPositionMobilityModel]()
    a.SetPosition(ns.Vector(0.0, 0.0, h_bs))
    b = ns.CreateObject[ns.ConstantPositionMobilityModel]()
    b.SetPosition(ns.Vector(d_2d_m, 0.0, h_ut))
    return -float(model.CalcRxPower(0.0, a, b))


@pytest.mark.parametrize("scenario", sorted(MODELS))
@pytest.mark.parametrize("los", [True, False])
@pytest.mark.parametrize("d_2d_m", [20.0, 100.0, 400.0, 1500.0])
@pytest.mark.parametrize("fc_hz", [3.5e9, 28e9])
def test_matches_ns3(scenario, los, d_2d_m, fc_hz):
    _, h_bs, h_ut = MODELS[scenario]
    d_3d = np.hypot(d_2d_m, h_bs - h_ut)
    ours = float(path_loss_db(scenario, d_3d, fc_hz, h_bs, h_ut, los))
    theirs = _ns3_path_loss_db(scenario, d_2d_m, fc_hz, los)
    assert ours == pytest.approx(theirs, abs=1e-6), f"{scenario} los={los} d={d_2d_m} fc={fc_hz}: {ours} vs {theirs}"
