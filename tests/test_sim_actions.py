"""10-D absolute action ↔ rotation representations ↔ robosuite 7-D delta action."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError, FGOStudioError
from fgo_studio.sim.actions import (
    abs10_from_delta7,
    axis_angle_from_matrix,
    delta7_from_abs10,
    make_abs10,
    matrix_from_axis_angle,
    matrix_from_rot6d,
    osc_absolute_from_abs10,
    rot6d_from_matrix,
    split_abs10,
)


def _rotations(n=64, seed=0):
    return Rotation.random(n, random_state=seed).as_matrix()


def test_rot6d_matrix_round_trip():
    R = _rotations()
    r6 = rot6d_from_matrix(R)
    assert r6.shape == (64, 6)
    np.testing.assert_allclose(r6[:, :3], R[:, :, 0])
    np.testing.assert_allclose(matrix_from_rot6d(r6), R, atol=1e-12)


def test_rot6d_gram_schmidt_projects_any_input_to_a_rotation():
    rng = np.random.default_rng(1)
    raw = rng.normal(size=(100, 6))
    R = matrix_from_rot6d(raw)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # first column keeps the direction of the first 3-vector
    np.testing.assert_allclose(R[:, :, 0], raw[:, :3] / np.linalg.norm(raw[:, :3], axis=1, keepdims=True), atol=1e-12)


def test_axis_angle_matrix_round_trip():
    R = _rotations(seed=2)
    v = axis_angle_from_matrix(R)
    assert np.all(np.linalg.norm(v, axis=-1) <= np.pi + 1e-9)
    np.testing.assert_allclose(matrix_from_axis_angle(v), R, atol=1e-10)
    # a known one: 90 degrees about z
    Rz = matrix_from_axis_angle(np.array([0, 0, np.pi / 2]))
    np.testing.assert_allclose(Rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_rot6d_to_axis_angle_chain():
    R = _rotations(seed=3)
    v = axis_angle_from_matrix(matrix_from_rot6d(rot6d_from_matrix(R)))
    np.testing.assert_allclose(matrix_from_axis_angle(v), R, atol=1e-10)


def test_abs10_pack_and_osc_input():
    R = _rotations(1, seed=4)[0]
    a = make_abs10([0.1, -0.2, 1.0], R, 1.0)
    assert a.shape == (10,)
    pos, R2, g = split_abs10(a)
    np.testing.assert_allclose(pos, [0.1, -0.2, 1.0])
    np.testing.assert_allclose(R2, R, atol=1e-12)
    assert g == 1.0
    osc = osc_absolute_from_abs10(a)
    assert osc.shape == (7,)
    np.testing.assert_allclose(Rotation.from_rotvec(osc[3:6]).as_matrix(), R, atol=1e-10)


def test_delta_abs_round_trip_within_limits():
    rng = np.random.default_rng(5)
    for R0, seed in zip(_rotations(10, seed=6), range(10)):
        p0 = rng.normal(size=3)
        delta = np.r_[rng.uniform(-0.9, 0.9, 6), rng.choice([-1.0, 1.0])]
        a10 = abs10_from_delta7(delta, p0, R0)
        back = delta7_from_abs10(a10, p0, R0)
        np.testing.assert_allclose(back, delta, atol=1e-9)
        # position moved by exactly delta * 5 cm
        np.testing.assert_allclose(a10[:3] - p0, delta[:3] * 0.05, atol=1e-12)


def test_delta_is_clipped_for_far_targets():
    R0 = np.eye(3)
    a10 = make_abs10([1.0, 0.0, 0.0], R0, -1.0)
    d = delta7_from_abs10(a10, np.zeros(3), R0)
    np.testing.assert_allclose(d, [1, 0, 0, 0, 0, 0, -1])


def test_bad_actions_raise_clear_errors():
    with pytest.raises(ConfigError, match=r"shape \(10,\)"):
        split_abs10(np.zeros(7))
    with pytest.raises(FGOStudioError, match="finite"):
        split_abs10(np.r_[np.full(3, np.nan), 1, 0, 0, 0, 1, 0, 0])
    with pytest.raises(ConfigError, match="parallel"):
        matrix_from_rot6d(np.array([1.0, 0, 0, 2.0, 0, 0]))
