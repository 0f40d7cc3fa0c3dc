"""FleetGuide (the small-fleet rule for serve's external vehicles): one slot per system id, never reused."""
import numpy as np

from gcs_mec.external.small_fleet import FleetGuide
from gcs_mec.mec import messages as mm
from gcs_mec.twin import small_fleet as sf
from missions import builtin_mission, load_mission


def test_every_new_sysid_gets_its_own_slot_even_after_many_joined():
    mission = load_mission(builtin_mission("paper_plant"))
    guide = FleetGuide(mission, sf.SmallFleetConfig(below=3))
    sysids = list(range(1, 12))  # far more vehicles over time than `below`
    for k, sysid in enumerate(sysids):
        x, y = 300.5 + k, 320.5
        report = mm.StateReport(sysid, k, x, y, 60.0, x, y, 60.0, 0)
        move = guide.move(report, (int(x), int(y)), located=False, fleet_size=2)
        assert move is not None
    assert sorted(guide.slots.values()) == list(range(len(sysids)))
    assert guide.state.vertex.shape == (len(sysids),) and guide.pos.shape == (len(sysids), 2)
    assert np.isfinite(guide.state.d_m).sum() == len(sysids)  # every reading kept in the shared buffer
