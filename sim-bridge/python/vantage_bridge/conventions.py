"""Pose conventions at the Habitat edge.

Both worlds are y-up in metres (Habitat-Sim loads glTF/GLB scenes as they are), so
positions carry over unchanged. The cameras differ: Habitat's sensor frame is OpenGL's
(x right, y up, looking down -z), ours is OpenCV's (x right, y down, z forward). Our
camera is Habitat's turned 180 degrees about its x axis:

    world_from_ours = world_from_habitat_camera * R_x(180 deg)

and as quaternions (x, y, z, w): q_ours = q_habitat * (1, 0, 0, 0). Habitat writes
quaternions as (w, x, y, z) (numpy-quaternion); ours travel as (x, y, z, w).
"""

import math

# 180 degrees about x, (x, y, z, w)
X_180 = (1.0, 0.0, 0.0, 0.0)


def quat_mul(a, b):
    """Hamilton product of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_normalise(q):
    n = math.sqrt(sum(c * c for c in q))
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"quaternion {q} has no direction")
    return tuple(c / n for c in q)


def quat_rotate(q, v):
    """Rotates the 3-vector v by the unit (x, y, z, w) quaternion q."""
    x, y, z, w = q
    qv = (v[0], v[1], v[2], 0.0)
    conj = (-x, -y, -z, w)
    r = quat_mul(quat_mul(q, qv), conj)
    return r[:3]


def yaw_quat(yaw_rad):
    """Rotation by yaw about +y (positive turns left, as Habitat's turn_left)."""
    return (0.0, math.sin(yaw_rad / 2.0), 0.0, math.cos(yaw_rad / 2.0))


def ours_from_habitat(position, rotation_wxyz):
    """Our (translation, rotation_xyzw) world_from_camera from a Habitat sensor state."""
    w, x, y, z = rotation_wxyz
    q = quat_mul(quat_normalise((x, y, z, w)), X_180)
    return tuple(float(c) for c in position), quat_normalise(q)


def habitat_from_ours(translation, rotation_xyzw):
    """The inverse of `ours_from_habitat`: (position, rotation_wxyz)."""
    # R_x(180) is its own inverse
    x, y, z, w = quat_normalise(quat_mul(rotation_xyzw, X_180))
    return tuple(float(c) for c in translation), (w, x, y, z)
