"""The report's roll–pitch–yaw matrix, eq 17.

The report's names differ from aerospace usage: **roll α is about z_B, pitch β about y_B and
yaw γ about x_B**, applied about fixed axes in the order γ, β, α, so R = Rz(α)·Ry(β)·Rx(γ).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def rpy_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """R = Rz(α)·Ry(β)·Rx(γ) of eq 17, for scalars or arrays of angles (radians).

    Returns shape ``(..., 3, 3)`` broadcast from the inputs. Example: ``rpy_matrix(np.pi/2, 0, 0)``
    turns x_B into y_B.
    """
    a = np.asarray(roll, dtype=float)
    b = np.asarray(pitch, dtype=float)
    g = np.asarray(yaw, dtype=float)
    a, b, g = np.broadcast_arrays(a, b, g)
    ca, sa = np.cos(a), np.sin(a)
    cb, sb = np.cos(b), np.sin(b)
    cg, sg = np.cos(g), np.sin(g)
    r = np.empty((*a.shape, 3, 3))
    r[..., 0, 0] = ca * cb
    r[..., 0, 1] = ca * sb * sg - sa * cg
    r[..., 0, 2] = ca * sb * cg + sa * sg
    r[..., 1, 0] = sa * cb
    r[..., 1, 1] = sa * sb * sg + ca * cg
    r[..., 1, 2] = sa * sb * cg - ca * sg
    r[..., 2, 0] = -sb
    r[..., 2, 1] = cb * sg
    r[..., 2, 2] = cb * cg
    return r


def matrix_to_rpy(r: ArrayLike) -> FloatArray:
    """Inverse of :func:`rpy_matrix` for |β| < 90°: angles (..., 3) as (α, β, γ)."""
    m = np.asarray(r, dtype=float)
    roll = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    return np.stack([roll, pitch, yaw], axis=-1)
