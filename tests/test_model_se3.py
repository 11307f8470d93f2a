"""Rotation vectors in handcli.model.se3 against scipy's Rotation (an independent
implementation), on the batched path and on the scalar path a single matrix or vector
takes, near the identity and near pi included."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handcli.model.se3 import matrix_from_rotvec, rotvec_from_matrix


def _rotvecs(rng: np.random.Generator) -> np.ndarray:
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0.0, 3.0, 30), 10.0 ** rng.uniform(-12, -4, 10),
                             np.pi - 10.0 ** rng.uniform(-7, -0.7, 20)])
    return axes * angles[:, None]


def test_matrix_from_rotvec_matches_scipy_single_and_batched(rng):
    v = _rotvecs(rng)
    want = Rotation.from_rotvec(v).as_matrix()
    np.testing.assert_allclose(matrix_from_rotvec(v), want, atol=1e-14)
    single = np.array([matrix_from_rotvec(x) for x in v])
    np.testing.assert_allclose(single, want, atol=1e-14)


def test_rotvec_from_matrix_matches_scipy_single_and_batched(rng):
    v = _rotvecs(rng)
    R = Rotation.from_rotvec(v).as_matrix()
    batched = rotvec_from_matrix(R)
    single = np.array([rotvec_from_matrix(m) for m in R])
    np.testing.assert_allclose(single, batched, atol=1e-14)
    # near pi the vector is defined up to its sign: compare the rotations, and the
    # vectors themselves away from pi
    np.testing.assert_allclose(Rotation.from_rotvec(single).as_matrix(), R, atol=1e-9)
    away = np.linalg.norm(v, axis=1) < 2.9
    np.testing.assert_allclose(single[away], v[away], atol=1e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, np.pi - 1e-3, np.pi - 1e-6])
def test_round_trip_on_one_rotation(angle):
    v = angle * np.array([0.6, -0.48, 0.64])
    back = rotvec_from_matrix(matrix_from_rotvec(v))
    np.testing.assert_allclose(back, v, atol=1e-8 if angle > 3 else 1e-14)
