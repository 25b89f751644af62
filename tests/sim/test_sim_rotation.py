"""The simulator's rotation helpers against an oracle no one here wrote:
``scipy.spatial.transform.Rotation``, over a seeded random sweep of attitudes and vectors.

Conventions: our quaternion is (w, x, y, z), scipy's (x, y, z, w); our Euler angles are PX4's
ZYX (yaw, pitch, roll about the moving axes), scipy's intrinsic ``"ZYX"``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim import rotation as rot

N = 2000
TOL = 1e-12


def _random_quats(seed: int, n: int = N) -> list[tuple[float, float, float, float]]:
    rs = Rotation.random(n, random_state=seed)
    out = []
    for x, y, z, w in rs.as_quat():
        out.append((float(w), float(x), float(y), float(z)))
    return out


def _scipy(q: tuple[float, float, float, float]) -> Rotation:
    w, x, y, z = q
    return Rotation.from_quat([x, y, z, w])


def _vec(rng: np.random.Generator) -> tuple[float, float, float]:
    v = rng.normal(size=3) * 10.0
    return float(v[0]), float(v[1]), float(v[2])


def test_vector_rotations_match_scipy() -> None:
    rng = np.random.default_rng(1)
    for q in _random_quats(1):
        v = _vec(rng)
        r = _scipy(q)
        assert rot.frd_to_ned(q, v) == pytest.approx(tuple(r.apply(v)), abs=TOL * 100)
        assert rot.ned_to_frd(q, v) == pytest.approx(tuple(r.inv().apply(v)), abs=TOL * 100)
        assert rot.body_z_ned(q) == pytest.approx(tuple(r.apply([0.0, 0.0, 1.0])), abs=TOL)
        m = np.array(rot.matrix_from_quat(q))
        assert np.allclose(m, r.as_matrix(), atol=TOL)


def test_matrix_to_quaternion_matches_scipy_up_to_sign() -> None:
    for q in _random_quats(2):
        r = _scipy(q)
        got = rot.quat_from_matrix(tuple(tuple(float(x) for x in row) for row in r.as_matrix()))
        assert got[0] >= 0.0
        x, y, z, w = r.as_quat()
        want = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
        assert np.allclose(got, want, atol=1e-12)


def test_euler_both_ways_match_scipy_zyx() -> None:
    for q in _random_quats(3):
        r = _scipy(q)
        yaw, pitch, roll = r.as_euler("ZYX")
        if abs(abs(pitch) - math.pi / 2) < 1e-3:
            continue  # gimbal lock: the split between roll and yaw is not unique
        assert rot.euler_from_quat(q) == pytest.approx((roll, pitch, yaw), abs=1e-9)
        assert rot.yaw_from_quat(q) == pytest.approx(yaw, abs=1e-9)
        back = _scipy(rot.quat_from_euler(roll, pitch, yaw))
        assert (back.inv() * r).magnitude() < 1e-9
        tilt = math.acos(max(-1.0, min(1.0, r.apply([0.0, 0.0, 1.0])[2])))
        assert rot.tilt_rad(q) == pytest.approx(tilt, abs=1e-9)


def test_quaternion_product_matches_scipy_composition() -> None:
    qs = _random_quats(4)
    for a, b in zip(qs[::2], qs[1::2], strict=True):
        got = _scipy(rot.quat_multiply(a, b))
        assert (got.inv() * (_scipy(a) * _scipy(b))).magnitude() < 1e-9


def test_body_z_and_heading_give_that_axis_and_yaw() -> None:
    rng = np.random.default_rng(5)
    for _ in range(N):
        z = rng.normal(size=3)
        z[2] = abs(z[2]) + 0.05  # less than 90 degrees from level
        z = z / np.linalg.norm(z)
        yaw = float(rng.uniform(-math.pi, math.pi))
        q = rot.quat_from_body_z((float(z[0]), float(z[1]), float(z[2])), yaw)
        r = _scipy(q)
        assert np.allclose(r.apply([0.0, 0.0, 1.0]), z, atol=1e-12)
        assert r.as_euler("ZYX")[0] == pytest.approx(yaw, abs=1e-9)


def test_heading_frame_is_a_rotation_about_down() -> None:
    rng = np.random.default_rng(6)
    for _ in range(N):
        yaw = float(rng.uniform(-math.pi, math.pi))
        v = _vec(rng)
        want = Rotation.from_euler("z", yaw).apply(v)
        assert rot.heading_to_ned(yaw, v) == pytest.approx(tuple(want), abs=1e-12)
        assert -math.pi <= rot.wrap_pi(yaw + 4 * math.pi) < math.pi
        assert math.cos(rot.wrap_pi(yaw + 4 * math.pi)) == pytest.approx(math.cos(yaw))
