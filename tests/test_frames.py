"""A vehicle's local frame in the scenario's (etmav.core.frames): points, vectors and attitudes
out and back; the simulator reports each vehicle in its own local frame (origin and heading) and
takes an attitude target in it; the daemon takes every sample out of it, so that its state is
the scenario's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etmav.core.daemon_config import DaemonConfig
from etmav.core.frames import IDENTITY, LocalFrame
from etmav.mav import wire

FRAME = LocalFrame((1.5, 3.0, -0.2), 90.0)


def _rot(q: tuple[float, ...]) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_points_vectors_and_attitudes_go_out_and_back() -> None:
    assert FRAME.point_out((1.0, 0.0, 0.0)) == pytest.approx((1.5, 4.0, -0.2))  # north: east
    assert FRAME.vector_out((0.0, 1.0, 2.0)) == pytest.approx((-1.0, 0.0, 2.0))
    p = (0.3, -2.0, -5.0)
    assert FRAME.point_in(FRAME.point_out(p)) == pytest.approx(p)
    q = (math.cos(0.2), math.sin(0.2) * 0.6, 0.0, math.sin(0.2) * 0.8)
    out = FRAME.quat_out(q)
    c = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # Rz(90 deg)
    assert _rot(out) == pytest.approx(c @ _rot(q))  # R_scenario = Rz R_local
    assert FRAME.quat_in(out) == pytest.approx(q)
    assert IDENTITY.is_identity and not FRAME.is_identity
    with pytest.raises(ValueError, match="finite"):
        LocalFrame((0.0, math.nan, 0.0), 0.0)


def test_the_simulator_reports_a_vehicle_in_its_own_local_frame() -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    from sim.config import SimConfig, SpawnConfig
    from sim.mav.link import MemoryTransport
    from sim.runtime import VehicleRuntime

    spawn = SpawnConfig(
        pos_ned_m=(2.0, 1.0, -4.0),
        yaw_deg=30.0,
        airborne=True,
        vel_ned_m_s=(1.0, 0.0, 0.0),
        local_origin_ned_m=FRAME.origin_ned_m,
        local_yaw_deg=FRAME.yaw_deg,
    )
    rt = VehicleRuntime(
        SimConfig(spawns=(spawn,)),
        0,
        boot_unix_s=0.0,
        transport_for=lambda lc, i: MemoryTransport(),
    )
    try:
        st = rt.vehicle.state
        mav = mavlink2.MAVLink(None)
        msgs = {}
        for build in rt.endpoint.telemetry.builders.values():
            c, args = build(rt.endpoint.state(), 0.0)
            m = mav.decode(bytearray(rt.links[0].encoder.frame(c, *args)))
            msgs[m.get_type()] = m
        lp = msgs["LOCAL_POSITION_NED"]
        assert (lp.x, lp.y, lp.z) == pytest.approx(FRAME.point_in(st.pos_ned_m), abs=1e-5)
        assert (lp.vx, lp.vy, lp.vz) == pytest.approx(FRAME.vector_in(st.vel_ned_m_s), abs=1e-5)
        assert math.degrees(msgs["ATTITUDE"].yaw) == pytest.approx(30.0 - 90.0, abs=1e-3)
        aq = msgs["ATTITUDE_QUATERNION"]
        assert (aq.q1, aq.q2, aq.q3, aq.q4) == pytest.approx(FRAME.quat_in(st.quat_wxyz), abs=1e-6)
        assert msgs["GLOBAL_POSITION_INT"].hdg == 3000  # the true heading, north-referenced
    finally:
        rt.close()


def test_the_daemon_takes_each_sample_out_of_the_local_frame() -> None:
    from etmav.companion.telemetry import VehicleTelemetry

    tel = VehicleTelemetry(DaemonConfig(hover_thrust=0.5), (0.0, 0.0, -5.0), FRAME)
    tel.take_hover_thrust({})
    est = tel.estimator
    assert est is not None
    local_p, local_v = (1.0, 2.0, -5.0), (0.5, 0.0, 0.0)
    q = FRAME.quat_in((1.0, 0.0, 0.0, 0.0))  # facing the scenario's north
    for k in range(5):
        ms = 100 + 20 * k
        tel.on_sample(wire.LocalPositionNed(1, 1, ms, *local_p, *local_v), 0.1 + 0.02 * k)
        tel.on_sample(wire.AttitudeQuaternion(1, 1, ms, *q, 0.0, 0.0, 0.0), 0.1 + 0.02 * k)
    x = est.state().x  # per axis (p, v, a), the position from the target (0, 0, -5)
    expected = np.asarray(FRAME.point_out(local_p)) - (0.0, 0.0, -5.0)
    assert x[:, 0] == pytest.approx(expected, abs=0.05)
    assert x[:, 1] == pytest.approx(FRAME.vector_out(local_v), abs=0.05)
    assert est.rot_rows[0][0] == pytest.approx(1.0)  # the body's x along the scenario's north
