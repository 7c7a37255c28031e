"""Vehicle model (GOPS 3-DOF semi-implicit bicycle) and collision geometry."""
import dataclasses
import math

import numpy as np
import pytest
import torch

from gops_dsacd.env.env_vehicle.geometry import (circle_params, heading_error, lateral_error_to_line,
                                                 vehicle_hits_box, vehicles_collide, wrap_angle)
from gops_dsacd.env.env_vehicle.vehicle_dynamics import VehicleParams, kinematic_step, step_numpy, step_torch

P = VehicleParams()
KF, KR, LF, LR, M, IZ, DT = -128915.5, -85943.6, 1.06, 1.85, 1412.0, 1536.7, 0.1


def _rand(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.column_stack([rng.normal(0, 10, n), rng.normal(0, 10, n), rng.uniform(-3, 3, n), rng.uniform(0, 30, n),
                         rng.normal(0, 1, n), rng.normal(0, 0.5, n)])
    a = np.column_stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-3, 3, n)])
    return s, a


def test_params_are_frozen_with_gops_defaults():
    assert (P.k_f, P.k_r, P.l_f, P.l_r, P.m, P.I_z, P.dt) == (KF, KR, LF, LR, M, IZ, DT)
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.m = 1.0
    with pytest.raises(ValueError, match="k_f"):
        VehicleParams(k_f=1.0)


def test_hand_computed_step_simple():
    # state [0,0,0,10,0,0], action [0.1, 1]: cos=1, sin=0, v=omega=0, so only the steer terms survive.
    out = step_numpy(np.array([[0.0, 0, 0, 10, 0, 0]]), np.array([[0.1, 1.0]]))[0]
    v2 = 0.1 * 128915.5 * 0.1 * 10 / (1412 * 10 + 0.1 * (128915.5 + 85943.6))  # 12891.55 / 35605.91
    w2 = 0.1 * 1.06 * 128915.5 * 0.1 * 10 / (1536.7 * 10 + 0.1 * (1.06**2 * 128915.5 + 1.85**2 * 85943.6))
    assert v2 == pytest.approx(0.3620618, abs=1e-6) and w2 == pytest.approx(0.2305705, abs=1e-6)
    np.testing.assert_allclose(out, [1.0, 0.0, 0.0, 10.1, v2, w2], rtol=1e-13, atol=1e-13)


def test_hand_computed_step_general():
    x, y, phi, u, v, w, d, ax = 1.0, 2.0, 0.3, 12.0, 0.4, -0.2, -0.05, -2.0
    lk = LF * KF - LR * KR
    exp = [x + DT * (u * math.cos(phi) - v * math.sin(phi)), y + DT * (u * math.sin(phi) + v * math.cos(phi)),
           phi + DT * w, u + DT * ax,
           (M * v * u + DT * lk * w - DT * KF * d * u - DT * M * u * u * w) / (M * u - DT * (KF + KR)),
           (IZ * w * u + DT * lk * v - DT * LF * KF * d * u) / (IZ * u - DT * (LF**2 * KF + LR**2 * KR))]
    out = step_numpy(np.array([[x, y, phi, u, v, w]]), np.array([[d, ax]]))[0]
    np.testing.assert_allclose(out, exp, rtol=1e-12, atol=1e-12)


def test_batch_equals_single_and_numpy_equals_torch():
    s, a = _rand(64)
    batch = step_numpy(s, a)
    for i in range(0, 64, 7):
        np.testing.assert_array_equal(step_numpy(s[i:i + 1], a[i:i + 1])[0], batch[i])
    np.testing.assert_array_equal(step_numpy(s[3], a[3]), batch[3])  # a 1-D single state works too
    tt = step_torch(torch.tensor(s, dtype=torch.float64), torch.tensor(a, dtype=torch.float64)).numpy()
    assert tt.shape == (64, 6)
    np.testing.assert_allclose(tt, batch, rtol=1e-12, atol=1e-12)


def test_straight_driving_keeps_lateral_states_zero():
    s = np.array([[0.0, 0, 0, 8, 0, 0], [5.0, 0, 0, 20, 0, 0]])
    for _ in range(50):
        s2 = step_numpy(s, np.zeros((2, 2)))
        np.testing.assert_allclose(s2[:, 0], s[:, 0] + s[:, 3] * DT, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(s2[:, [1, 2, 4, 5]], 0.0)
        np.testing.assert_array_equal(s2[:, 3], s[:, 3])
        s = s2


def test_zero_speed_is_finite_and_speed_is_floored():
    s = np.array([[0.0, 0, 0, 0, 0.3, 0.1], [0.0, 0, 0, 0, 0, 0]])
    out = step_numpy(s, np.array([[0.4, 0.0], [0.4, -5.0]]))
    assert np.all(np.isfinite(out))
    # u = 0: steer has no effect, v/omega decay through the finite denominators -dt(k_f+k_r), -dt(l^2 k).
    lk = LF * KF - LR * KR
    assert out[0, 4] == pytest.approx(DT * lk * 0.1 / (-DT * (KF + KR)), abs=1e-15)
    assert out[0, 5] == pytest.approx(DT * lk * 0.3 / (-DT * (LF**2 * KF + LR**2 * KR)), abs=1e-15)
    assert out[1, 3] == 0.0  # braking at standstill does not reverse (u_min = 0)
    np.testing.assert_array_equal(out[1], 0.0)
    tt = step_torch(torch.tensor(s), torch.tensor([[0.4, 0.0], [0.4, -5.0]], dtype=torch.float64))
    np.testing.assert_allclose(tt.numpy(), out, rtol=1e-12, atol=1e-15)
    # A long stop-and-go run stays finite.
    s = np.zeros((1, 6))
    for k in range(200):
        s = step_numpy(s, np.array([[0.3 * math.sin(k / 7), 2.0 * math.sin(k / 11)]]))
    assert np.all(np.isfinite(s)) and s[0, 3] >= 0.0


def test_constant_left_steer_turns_left():
    s = np.array([[0.0, 0, 0, 10, 0, 0]])
    for _ in range(30):
        s = step_numpy(s, np.array([[0.05, 0.0]]))
        assert s[0, 5] > 0.0  # positive yaw rate
    assert s[0, 1] > 1.0 and s[0, 2] > 0.0  # y grows, heading turned left
    # Right steer mirrors it.
    r = np.array([[0.0, 0, 0, 10, 0, 0]])
    for _ in range(30):
        r = step_numpy(r, np.array([[-0.05, 0.0]]))
    np.testing.assert_allclose(r[0, [1, 2, 4, 5]], -s[0, [1, 2, 4, 5]], rtol=1e-12)


def test_torch_gradient_wrt_action():
    s = torch.tensor([[0.0, 0, 0.1, 10, 0.2, 0.1]], dtype=torch.float64)
    a = torch.tensor([[0.05, 1.0]], dtype=torch.float64, requires_grad=True)
    out = s
    for _ in range(3):
        out = step_torch(out, a)
    (out[0, 1] + out[0, 5] + out[0, 3]).backward()
    assert a.grad is not None and torch.all(torch.isfinite(a.grad)) and a.grad[0, 0] > 0 and a.grad[0, 1] > 0
    assert step_torch(s.float(), a.float()).dtype == torch.float32


def test_kinematic_step():
    out = kinematic_step(np.array([[0.0, 0, 0, 10], [1.0, 1, math.pi / 2, 1]]), np.array([1.0, -20.0]),
                         np.array([0.0, 0.2]))
    np.testing.assert_allclose(out, [[1.0, 0, 0, 10.1], [1.0, 1.1, math.pi / 2 + 0.02, 0.0]], atol=1e-12)


# ---- geometry -----------------------------------------------------------------------------------
L, W = 6.0, 4.0  # d = 1.5, r = 2.5 exactly: the touching distance 2r = 5 is exact in float


def test_circle_params_defaults():
    d, r = circle_params()
    assert d == pytest.approx(1.2) and r == pytest.approx(math.sqrt(1.2**2 + 1.0))
    assert circle_params(L, W) == (1.5, 2.5)


def test_vehicles_touching_overlapping_separated():
    a = np.zeros((1, 3))
    side = lambda dy: np.array([[0.0, dy, 0.0]])
    kw = dict(length=L, width=W)
    assert not vehicles_collide(a, side(5.0), **kw)[0]  # touching exactly at 2r: NOT a collision (strict <)
    assert vehicles_collide(a, side(4.999), **kw)[0]  # overlap
    assert not vehicles_collide(a, side(5.5), **kw)[0]  # separated
    assert not vehicles_collide(a, side(5.5), margin=0.5, **kw)[0]  # touching the margin boundary
    assert vehicles_collide(a, side(5.5), margin=0.6, **kw)[0]  # inside the safety margin
    # Nose to tail: centres 3 + 5 = 8 apart along x touch, 7.9 overlap.
    assert not vehicles_collide(a, np.array([[8.0, 0, 0]]), **kw)[0]
    assert vehicles_collide(a, np.array([[7.9, 0, 0]]), **kw)[0]
    # a margin below -(r_a + r_b) flipped the squared test: vehicles 100 m apart "collided"
    assert not vehicles_collide(a, side(100.0), margin=-4.9, **kw)[0]
    with pytest.raises(ValueError, match=r"margin=-6.0: allowed: a number >= -\(r_a \+ r_b\) = -5"):
        vehicles_collide(a, side(100.0), margin=-6.0, **kw)


def test_vehicles_rotated_90_degrees_and_batch():
    kw = dict(length=L, width=W)
    a = np.zeros((3, 3))
    # b turned 90 deg, 6 m ahead: its circles at (6, +/-1.5); nearest a circle (1.5, 0): dist = sqrt(4.5^2+1.5^2)=4.74 < 5.
    b = np.array([[6.0, 0, math.pi / 2], [6.7, 0, math.pi / 2], [6.0, 0, 0.0]])
    # 6.7: dist = sqrt(5.2^2 + 1.5^2) = 5.41 > 5 -> free; aligned at 6: dist 3 < 5 -> hit.
    np.testing.assert_array_equal(vehicles_collide(a, b, **kw), [True, False, True])
    # Symmetric and broadcasting a single ego against many.
    np.testing.assert_array_equal(vehicles_collide(b, a, **kw), [True, False, True])
    np.testing.assert_array_equal(vehicles_collide(np.zeros((1, 3)), b, **kw), [True, False, True])


def test_vehicle_vs_box():
    kw = dict(length=L, width=W)  # circles at x +/- 1.5 along the heading, r = 2.5
    box = (10.0, 0.0, 2.0, 1.0, 0.0)  # axis-aligned, x in [8, 12], y in [-1, 1]
    poses = np.array([[10.0, 0, 0],  # inside
                      [4.0, 0, 0],  # front circle (5.5, 0) is 2.5 from the face x=8: touching -> no hit
                      [4.1, 0, 0],  # 2.4 from the face: hit
                      [0.0, 0, 0]])  # far outside
    np.testing.assert_array_equal(vehicle_hits_box(poses, box, **kw), [True, False, True, False])
    # Corner case, box corner (8, 1): front circle (pose x + 1.5) at (8 - 1.8, 1 + 1.8) is 1.8*sqrt2 = 2.546 > 2.5
    # from the corner -> free, although its x-gap and y-gap (1.8 each) are both < r (a per-axis test would hit).
    corner_free = np.array([[8 - 1.8 - 1.5, 1 + 1.8, 0.0]])
    assert not vehicle_hits_box(corner_free, box, **kw)[0]
    corner_hit = np.array([[8 - 1.7 - 1.5, 1 + 1.7, 0.0]])  # 1.7*sqrt2 = 2.404 < 2.5
    assert vehicle_hits_box(corner_hit, box, **kw)[0]
    # Rotated box: the same box turned 90 deg spans x in [9, 11], y in [-2, 2]; the pose at 4.1 is now free.
    rot = (10.0, 0.0, 2.0, 1.0, math.pi / 2)
    np.testing.assert_array_equal(vehicle_hits_box(poses, rot, **kw), [True, False, False, False])
    assert vehicle_hits_box(np.array([[5.1, 0.0, 0.0]]), rot, **kw)[0]  # front circle 2.4 from face x=9


def test_lane_helpers():
    xy = np.array([[3.0, 1.5], [-2.0, -0.5]])
    np.testing.assert_allclose(lateral_error_to_line(xy), [1.5, -0.5])
    # Line along +y through (1, 0): a point at x = 0 is on its left.
    np.testing.assert_allclose(lateral_error_to_line(np.array([[0.0, 7.0]]), (1.0, 0.0), math.pi / 2), [1.0],
                               atol=1e-12)
    assert wrap_angle(math.pi) == pytest.approx(math.pi) and wrap_angle(-math.pi) == pytest.approx(math.pi)
    np.testing.assert_allclose(heading_error(np.array([0.1, 2 * math.pi + 0.1, -3.0]), 0.0),
                               [0.1, 0.1, -3.0], atol=1e-12)
    assert heading_error(3.0, -3.0) == pytest.approx(6.0 - 2 * math.pi)
    e = heading_error(np.linspace(-20, 20, 401), 0.7)
    assert np.all(e > -math.pi) and np.all(e <= math.pi)


def test_u_min_below_the_singular_speed_or_nan_is_refused():
    singular = 0.1 * (-128915.5 - 85943.6) / 1412.0  # about -15.22 m/s
    for bad in (float("nan"), -20.0, singular):
        with pytest.raises(ValueError, match="u_min"):
            VehicleParams(u_min=bad)
    assert VehicleParams(u_min=-np.inf).u_min == -np.inf and VehicleParams(u_min=-15.0).u_min == -15.0


def test_wrap_angle_stays_in_the_half_open_interval():
    from gops_dsacd.env.env_vehicle.geometry import wrap_angle
    angles = np.array([np.nextafter(np.pi, 4.0), -np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.3, -0.3])
    out = wrap_angle(angles)
    assert np.all(out > -np.pi) and np.all(out <= np.pi)
    assert out[0] == pytest.approx(np.pi) and out[5] == pytest.approx(0.3) and out[6] == pytest.approx(-0.3)


def test_step_torch_takes_the_action_to_the_state_dtype_and_device():
    state = torch.zeros(3, 6, dtype=torch.float64)
    state[:, 3] = 8.0
    out = step_torch(state, torch.tensor([[0.1, 1.0]] * 3, dtype=torch.float32), VehicleParams())
    assert out.dtype == torch.float64
    assert torch.allclose(out, torch.from_numpy(step_numpy(state.numpy(), np.array([[0.1, 1.0]] * 3))), atol=1e-7)
