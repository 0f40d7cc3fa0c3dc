"""MAVSDK (4.x, in-process C library) as the ground station of a simulated vehicle."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio", reason="MAVSDK python package not installed")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from mavsdk_helpers import first as _first  # noqa: E402
from missions import builtin_mission, load_mission  # noqa: E402
from missions.geodesy import local_to_geodetic  # noqa: E402
from uav_firmware_sim.host import VehicleHost  # noqa: E402
from udp_helpers import free_udp_port

pytestmark = pytest.mark.timeout(40)


async def _scenario(mission, host: VehicleHost, port: int) -> None:
    v = host.vehicles[0]
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=5.0)
        assert system is not None, "MAVSDK did not discover the vehicle"
        assert await system.get_system_id() == 4
        tel, act, mis, par = TelemetryAsync(system), ActionAsync(system), MissionAsync(system), ParamAsync(system)

        # telemetry: position matches the vehicle's true position, disarmed, HOLD
        pos = await _first(tel.subscribe_position(), 5, lambda p: not math.isnan(p.latitude_deg))
        o = mission.config.geodetic_origin
        lat, lon, _ = local_to_geodetic(o, v.position_m[0], v.position_m[1], 0.0)
        assert pos.latitude_deg == pytest.approx(float(lat), abs=1e-6)
        assert pos.longitude_deg == pytest.approx(float(lon), abs=1e-6)
        assert await _first(tel.subscribe_armed(), 3) is False
        mode = await _first(tel.subscribe_flight_mode(), 3)
        assert mode.name == "HOLD"
        health = await _first(tel.subscribe_health(), 5, lambda h: h.is_global_position_ok and h.is_home_position_ok)
        assert health.is_local_position_ok and health.is_armable  # what MAVSDK examples wait for
        assert await par.get_param_float("PSO_C1") == pytest.approx(mission.config.pso.c1)

        # mission upload and download
        start = v.position_m
        offsets = [(25.0, 0.0), (25.0, 20.0), (-10.0, 15.0)]
        items = []
        for dx, dy in offsets:
            la, lo, _ = local_to_geodetic(o, start[0] + dx, start[1] + dy, 0.0)
            items.append(MissionItem(latitude_deg=float(la), longitude_deg=float(lo), relative_altitude_m=12.0,
                                     speed_m_s=5.0, is_fly_through=True))
        await mis.upload_mission(MissionPlan(items))
        back = await mis.download_mission()
        assert len(back.mission_items) == 3
        for a, b in zip(items, back.mission_items):
            assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-7)
            assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-7)
            assert b.relative_altitude_m == pytest.approx(12.0)

        # arm, take off, run the mission to its end
        await act.arm()
        assert await _first(tel.subscribe_armed(), 3, bool) is True
        await act.takeoff()
        await _first(tel.subscribe_in_air(), 5, bool)
        await mis.start_mission()
        await _first(tel.subscribe_flight_mode(), 3, lambda m: m.name == "MISSION")
        for _ in range(150):
            if await mis.is_mission_finished():
                break
            await asyncio.sleep(0.1)
        assert await mis.is_mission_finished()
        end = start + np.array(offsets[-1])
        assert np.allclose(v.position_m, end, atol=0.3)
        pos = await _first(tel.subscribe_position(), 3)
        assert pos.relative_altitude_m == pytest.approx(12.0, abs=0.3)


def test_mavsdk_ground_station():
    mission = load_mission(builtin_mission("paper_plant"))
    port = free_udp_port()
    host = VehicleHost(mission, 1, sysid_base=4, gcs_port_base=port, speedup=20.0, seed=5)
    host.start_thread()
    try:
        asyncio.run(_scenario(mission, host, port))
    finally:
        host.close()
