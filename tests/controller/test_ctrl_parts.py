"""Sheet reachability, contact law, ink, stiffness from covariance, damping, limits."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg
from quill_services.controller.contact import ContactParams, contact_force
from quill_services.controller.impedance import double_diag_damping
from quill_services.controller.ink import InkRecorder
from quill_services.controller.limits import LimitGains, limit_torque, saturate
from quill_services.controller.pen_plane import (
    PenPlane,
    PlaneUnreachable,
    check_plane,
    default_plane,
)
from quill_services.controller.robot_model import load_baxter_right_arm
from quill_services.controller.stiffness import (
    StiffnessParams,
    eigen_axes,
    learned_stiffness,
    precision,
    smooth,
)


@pytest.fixture(scope="module")
def robot():
    return load_baxter_right_arm()


def test_default_sheet_is_reachable_and_well_conditioned(robot):
    plane = default_plane()
    check = check_plane(robot, plane)
    assert len(check.points) == 18  # 3 x 3 grid at two heights
    assert max(p["position_cond"] for p in check.points) < 5.0
    assert min(p["joint_margin"] for p in check.points) > 0.3
    assert max(p["gravity_share"] for p in check.points) < 0.7
    # the pen is held perpendicular: its z axis is −n
    np.testing.assert_allclose(check.paper_R_pen[:, 2], [0, 0, -1], atol=1e-6)


@pytest.mark.parametrize(
    "centre",
    [(1.6, -0.4, -0.2), (0.65, -0.45, 1.2), (0.1, -0.2, -0.2)],
    ids=["too-far", "too-high", "inside-the-body"],
)
def test_unreachable_sheet_is_refused(robot, centre):
    R = default_plane().world_T_paper.rotation
    origin = np.asarray(centre) - R @ np.array([0.105, 0.074, 0.0])
    with pytest.raises(PlaneUnreachable, match="paper|sheet|pen"):
        check_plane(robot, PenPlane(pin.SE3(R, origin)))


def test_sheet_where_gravity_eats_the_torque_is_refused(robot):
    # on the table (z = -0.2) at the old spot the shoulder holds ~96 % of its limit at a corner
    R = default_plane().world_T_paper.rotation
    origin = np.array([0.65, -0.45, -0.2]) - R @ np.array([0.105, 0.074, 0.0])
    with pytest.raises(PlaneUnreachable, match="gravity"):
        check_plane(robot, PenPlane(pin.SE3(R, origin)))


def test_writer_refuses_an_unreachable_sheet(robot):
    from quill_services.controller.writer import Writer

    R = default_plane().world_T_paper.rotation
    with pytest.raises(PlaneUnreachable):
        Writer(robot, PenPlane(pin.SE3(R, np.array([2.0, 0.0, 0.0]))))


def test_contact_law():
    p = ContactParams()
    assert contact_force(0.001, 0.1, 0.0, -0.1, p) == (0.0, 0.0, 0.0)  # above the sheet
    fx, fy, fn = contact_force(-1e-4, 0.0, 0.0, 0.0, p)
    assert fn == pytest.approx(p.stiffness * 1e-4) and fx == fy == 0.0
    fx, fy, fn = contact_force(-1e-4, 0.05, -0.05, 0.0, p)  # sliding: friction opposes motion
    assert fx < 0 < fy and np.hypot(fx, fy) <= p.friction * fn + 1e-12
    assert np.hypot(fx, fy) > 0.9 * p.friction * fn  # Coulomb above v_eps
    assert contact_force(-1e-5, 0.0, 0.0, 1.0, p) == (0.0, 0.0, 0.0)  # leaving fast: never pulls


def test_ink_only_above_threshold_and_length_while_pen_up():
    ink = InkRecorder(threshold_n=0.5, min_step_mm=0.05)
    assert not ink.step(0.0, 1.0, 1.0, 0.4, True)
    for i in range(100):
        ink.step(0.001 * i, 1.0 + 0.1 * i, 1.0, 2.0, True)
    ink.step(0.2, 20.0, 1.0, 0.0, False)  # lifted: the trace ends
    for i in range(10):
        ink.step(0.3 + 0.001 * i, 30.0 + 0.1 * i, 1.0, 2.0, False)  # ink while "pen up"
    assert len(ink.strokes) == 2
    assert ink.strokes[0].length_mm() == pytest.approx(9.9, abs=1e-6)
    assert ink.between_strokes_mm == pytest.approx(0.9, abs=1e-6)


def test_learned_stiffness_normalization_bounds_and_axes():
    rng = np.random.default_rng(0)
    n = 200
    sx, sy = rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
    cov = np.column_stack([sx**2, np.zeros(n), sy**2])
    p = StiffnessParams(k_min=1.0, k_max=1e6)  # no clipping: the median is exact
    k = learned_stiffness(cov, p)
    l1, l2, _ = eigen_axes(k)
    assert np.median(np.concatenate([l1, l2])) == pytest.approx(p.nominal)
    # stiffness ∝ precision: the less variable axis is the stiffer one
    w = precision(cov, p.eps_mm2)
    ratio = k[:, [0, 2]] / w[:, [0, 2]]
    np.testing.assert_allclose(ratio, ratio[0, 0], rtol=1e-9)
    # with the default bounds every eigenvalue is in [100, 1500] N/m, also after smoothing
    kc = smooth(
        learned_stiffness(cov * np.geomspace(0.01, 100, n)[:, None], StiffnessParams()), 1e-3, 0.03
    )
    l1, l2, _ = eigen_axes(kc)
    assert l2.min() >= 100 - 1e-9 and l1.max() <= 1500 + 1e-9
    # an elongated covariance gives a stiff axis across it
    k1 = learned_stiffness(np.array([[4.0, 0.0, 0.25], [1.0, 0, 1.0]]), p)
    l1, l2, ang = eigen_axes(k1[:1])
    assert abs(np.cos(ang[0])) < 1e-9 and l1[0] > 10 * l2[0]


def test_double_diagonalization_damping():
    lam = np.array([[2.0, 0.3], [0.3, 1.0]])
    K = np.array([[800.0, -200.0], [-200.0, 300.0]])
    d = double_diag_damping((2.0, 0.3, 1.0), (800.0, -200.0, 300.0), 0.7)
    D = np.array([[d[0], d[1]], [d[1], d[2]]])
    s = scipy.linalg.sqrtm(lam).real
    si = np.linalg.inv(s)
    expect = 2 * 0.7 * s @ scipy.linalg.sqrtm(si @ K @ si).real @ s
    np.testing.assert_allclose(D, expect, rtol=1e-9)
    # in the modal coordinates of (Λ, K) each mode has damping ratio ξ
    w, V = scipy.linalg.eigh(K, lam)
    modal = V.T @ D @ V
    np.testing.assert_allclose(np.diag(modal), 2 * 0.7 * np.sqrt(w), rtol=1e-9)


def test_saturation_clips_and_reports():
    out, sat = saturate([10.0, -60.0, 3.0], [50.0, 50.0, 15.0])
    assert out == [10.0, -50.0, 3.0] and sat
    out, sat = saturate([1.0, 2.0], [5.0, 5.0])
    assert out == [1.0, 2.0] and not sat


def test_limit_barrier_pushes_back_and_brakes(robot):
    lim, g = robot.limits, LimitGains()
    q = (lim.q_min + lim.q_max) / 2
    assert np.all(limit_torque(q, np.zeros(7), lim, g) == 0.0)
    near = q.copy()
    near[1] = lim.q_min[1] + 0.01  # inside the margin band at the lower limit
    near[3] = lim.q_max[3] - 0.01
    tau = limit_torque(near, np.zeros(7), lim, g)
    assert tau[1] > 0 > tau[3] and np.count_nonzero(tau) == 2
    fast = np.zeros(7)
    fast[0] = 0.95 * lim.v_max[0]
    assert limit_torque(q, fast, lim, g)[0] < 0


def test_orientation_error_is_the_small_angle_rotation_vector():
    from quill_services.controller.impedance import ImpedanceController
    from quill_services.controller.writer import Writer

    w = Writer()
    ctrl = ImpedanceController(w.robot, w.plane, w.check.paper_R_pen, w.check.q_centre, 2.0)
    for dq in (0.0, 0.02, -0.05):
        ctrl.sense(w.q_ready + dq, np.zeros(7))
        Rt = np.array(ctrl.R_tip)[:3, :3]
        expect = pin.log3(np.array(ctrl.R_d) @ Rt.T)  # rotation taking the tip to R_d
        e = np.array(ctrl._orientation_error())
        np.testing.assert_allclose(
            e,
            np.sin(np.linalg.norm(expect)) * expect / max(np.linalg.norm(expect), 1e-12),
            atol=1e-9,
        )
