"""Rotations of the simulator, in one place: quaternions, rotation matrices, ZYX Euler angles.

Conventions (the project's): NED, body FRD; a quaternion ``(w, x, y, z)`` (Hamilton) rotates
body vectors into NED, ``v_ned = R(q) v_frd``; Euler angles are PX4's ZYX (yaw about down, then
pitch, then roll). ``tests/sim/test_sim_rotation.py`` checks every function here against
``scipy.spatial.transform.Rotation`` over a seeded random sweep.

Plain floats and tuples (no numpy): these run on the physics' hot path, where a small numpy array
costs more than the whole computation.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
Matrix3 = tuple[Vec3, Vec3, Vec3]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def frd_to_ned(q: Quat, v: Vec3) -> Vec3:
    """``R(q) v``: a body FRD vector in NED."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def ned_to_frd(q: Quat, v: Vec3) -> Vec3:
    """``R(q)^T v``: a NED vector in body FRD."""
    w, x, y, z = q
    return frd_to_ned((w, -x, -y, -z), v)


def body_z_ned(q: Quat) -> Vec3:
    """The body z axis (down through the airframe) in NED: the third column of ``R(q)``."""
    w, x, y, z = q
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


def matrix_from_quat(q: Quat) -> Matrix3:
    """``R(q)`` as rows."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_from_matrix(r: Matrix3 | tuple[tuple[float, ...], ...]) -> Quat:
    """Unit quaternion (w >= 0) of a rotation matrix (rows), by Shepperd's method."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """Body FRD -> NED quaternion from ZYX Euler angles (radians)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Quat | tuple[float, ...]) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) of a body FRD -> NED quaternion; pitch is clamped to
    [-90, 90] degrees where rounding pushes ``sin(pitch)`` past 1."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_from_quat(q: Quat | tuple[float, ...]) -> float:
    """The ZYX yaw (heading, radians in (-pi, pi]) of a body FRD -> NED quaternion."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_from_body_z(z_ned: Vec3, yaw: float) -> Quat:
    """The attitude whose body z axis (down) is the unit vector ``z_ned``, with heading ``yaw``.

    The body x axis lies in the vertical plane of the heading (perpendicular to the horizontal
    vector ``(-sin yaw, cos yaw, 0)``), so the ZYX yaw of the result is ``yaw`` exactly whenever
    the body is less than 90 degrees from level.
    """
    zx, zy, zz = z_ned
    hx, hy = -math.sin(yaw), math.cos(yaw)
    # x_b = h x z_b
    xx = hy * zz
    xy = -hx * zz
    xz = hx * zy - hy * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if n < 1e-9:  # body z horizontal, across the heading: any body x in the plane will do
        xx, xy, xz = 0.0, 0.0, -1.0
    else:
        xx, xy, xz = xx / n, xy / n, xz / n
    # y_b = z_b x x_b
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    return quat_from_matrix(((xx, yx, zx), (xy, yy, zy), (xz, yz, zz)))


def heading_to_ned(yaw: float, v: Vec3) -> Vec3:
    """A vector in the heading frame (x forward along ``yaw``, y right, z down: MAVLink's
    BODY_NED for velocities) in NED: a rotation by ``yaw`` about down."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """The Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def tilt_rad(q: Quat | tuple[float, ...]) -> float:
    """The angle between the body z axis and NED down (0 level, pi upside down)."""
    _w, x, y, _z = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def wrap_pi(angle: float) -> float:
    """``angle`` in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
