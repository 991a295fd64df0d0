"""NED geometry and quaternions: the single source of every frame convention in the project.

World frame: AirSim NED (x north, y east, z down; 30 m altitude is z = -30). Body frame: x forward,
y right, z down, rotated by the full attitude (roll, pitch, yaw). Heading frame: the body frame
without roll and pitch (x forward level, y right level, z down along the world's z), i.e. the world
frame rotated by yaw alone. Quaternions are numpy arrays in (x, y, z, w) order, as TravelUAV logs
store them. Yaw is the rotation about +z (down): positive turns right, clockwise seen from above.

Every result is the same bits on every machine, as recordings and shards must be: trigonometry is
fdlibm's (`aerialvla.kernel.fdlibm`), products and norms are written out rather than sent to BLAS.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from aerialvla.kernel import fdlibm

Vec = NDArray[np.float64]


def wrap_angle(a: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap radians into [-pi, pi)."""
    out = (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi
    return float(out) if out.ndim == 0 else out


def quat_norm(q: ArrayLike) -> float:
    x, y, z, w = map(float, q)  # scalar arithmetic: the ingest takes one per log tick
    return math.sqrt(x * x + y * y + z * z + w * w)


def vec_dot(a: ArrayLike, b: ArrayLike) -> float:
    """Dot product of two vectors, the products summed exactly then rounded once (math.fsum):
    np.dot and np.linalg.norm of a vector go to BLAS, whose kernel (and so the last bit) depends on
    the CPU; recordings must not."""
    return math.fsum(x * y for x, y in zip(np.ravel(a).tolist(), np.ravel(b).tolist(), strict=True))


def vec_norm(v: ArrayLike) -> float:
    """Euclidean norm of a vector, the same on every CPU (see `vec_dot`)."""
    return math.sqrt(vec_dot(v, v))


def rotate_rows(v: ArrayLike, m: ArrayLike) -> Vec:
    """v @ m for vector(s) v (..., 3) and a 3x3 matrix m, in a fixed order of IEEE operations:
    numpy's `@` calls BLAS, whose result depends on the CPU (see `vec_dot`)."""
    v = np.asarray(v, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    return v[..., 0, None] * m[0] + v[..., 1, None] * m[1] + v[..., 2, None] * m[2]


def quat_normalize(q: ArrayLike) -> Vec:
    q = np.asarray(q, dtype=np.float64)
    n = quat_norm(q)
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {q.tolist()}")
    return q / n


def quat_to_matrix(q: ArrayLike) -> Vec:
    """Rotation matrix R (body-to-world) of a unit (x, y, z, w) quaternion: v_world = R @ v_body."""
    x, y, z, w = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Vec:
    """(x, y, z, w) from intrinsic Z-Y-X Euler angles (yaw, then pitch, then roll), radians.

    Same order as AirSim's `euler_to_quaternion(roll, pitch, yaw)`; note the argument order
    (the official TravelUAV tools swap roll and pitch in one place: we do not).
    """
    cr, sr = fdlibm.cos(roll / 2), fdlibm.sin(roll / 2)
    cp, sp = fdlibm.cos(pitch / 2), fdlibm.sin(pitch / 2)
    cy, sy = fdlibm.cos(yaw / 2), fdlibm.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def euler_of(q: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) radians of an (x, y, z, w) quaternion; inverse of `quat_from_euler`."""
    x, y, z, w = quat_normalize(q)
    roll = fdlibm.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = fdlibm.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = fdlibm.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_of(q: ArrayLike) -> float:
    """The yaw of `euler_of(q)`, in scalar arithmetic (the ingest takes one per log tick)."""
    x, y, z, w = map(float, q)
    n = quat_norm((x, y, z, w))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {[x, y, z, w]}")
    x, y, z, w = x / n, y / n, z / n, w / n
    return fdlibm.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Vec:
    """Hamilton product a * b of (x, y, z, w) quaternions (apply b first, then a)."""
    ax, ay, az, aw = np.asarray(a, dtype=np.float64)
    bx, by, bz, bw = np.asarray(b, dtype=np.float64)
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def body_to_world(q: ArrayLike, v: ArrayLike) -> Vec:
    """Rotate body-frame vector(s) v (..., 3) into the world frame."""
    return rotate_rows(v, quat_to_matrix(q).T)


def world_to_body(q: ArrayLike, v: ArrayLike) -> Vec:
    """Rotate world-frame vector(s) v (..., 3) into the body frame of orientation q."""
    return rotate_rows(v, quat_to_matrix(q))


def world_to_heading(yaw: float, v: ArrayLike) -> Vec:
    """World vector(s) into the heading (yaw-only) frame of yaw: x forward level, y right level, z down."""
    c, s = fdlibm.cos(yaw), fdlibm.sin(yaw)
    v = np.asarray(v, dtype=np.float64)
    x = c * v[..., 0] + s * v[..., 1]
    y = -s * v[..., 0] + c * v[..., 1]
    return np.stack([x, y, v[..., 2]], axis=-1)
