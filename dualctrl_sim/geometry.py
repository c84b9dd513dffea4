"""Planar geometry of hyperstates and beliefs that every view of an episode draws the same
way (the Rerun recording and the rendered video): contact points and the belief's
position confidence ellipse."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaincinv

from dualctrl_sim.model import PX, PY, RBX, RBY, TH


def quaternions_z(angles: np.ndarray) -> np.ndarray:
    """xyzw quaternions of rotations by ``angles`` about +z (Rerun's convention)."""
    half = 0.5 * np.asarray(angles)
    return np.column_stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)])


def contact_points(hyperstates: np.ndarray) -> np.ndarray:
    """World-frame contact points ``p + R(theta) r_b`` of a series of hyperstates (N x 2)."""
    c, s = np.cos(hyperstates[:, TH]), np.sin(hyperstates[:, TH])
    x = hyperstates[:, PX] + c * hyperstates[:, RBX] - s * hyperstates[:, RBY]
    y = hyperstates[:, PY] + s * hyperstates[:, RBX] + c * hyperstates[:, RBY]
    return np.column_stack([x, y])


def position_ellipse_axes(covs: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (N x 2) and the angle of the first axis about +z (N) of the position
    confidence ellipses: axes sqrt(chi2_2(confidence) * eigenvalue) along the eigenvectors
    of each covariance's 2x2 position block."""
    values, vectors = np.linalg.eigh(covs[:, :2, :2])
    scale = math.sqrt(2.0 * gammaincinv(1.0, confidence))  # sqrt(chi2_2.ppf(confidence))
    semi_axes = scale * np.sqrt(np.maximum(values, 0.0))
    return semi_axes, np.arctan2(vectors[:, 1, 0], vectors[:, 0, 0])


def position_ellipses(covs: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """The same ellipses as flat ellipsoids: half-sizes (N x 3, 1 cm thick) and xyzw
    rotations (N x 4)."""
    semi_axes, angle = position_ellipse_axes(covs, confidence)
    half = np.column_stack([semi_axes, np.full(len(covs), 0.01)])
    return half, quaternions_z(angle)
