"""Task-space impedance with force regulation along the paper normal (algorithms.md §5.3).

Task: the pen tip, 6-D, in paper axes (x, y in the sheet, z its outward normal). Per step:

    F_xy  = K_t e_xy + D_t ė_xy + μ̂ f_n v̂_d                       (in-plane spring-damper)
    F_z   = −(f* + k_p e_f + k_i ∫e_f) − d_z ż                      (writing: force PI)
          =  k_z (z_d − z) + d_z (ż_d − ż)                           (otherwise: position)
    F_rot = k_rot ½vee(R_e − R_eᵀ) − D_rot ω,  R_e = R_d Rᵀ          (pen held perpendicular)
    F    += Λ (a_d − J̇ q̇)                                           (feed-forward, 6-D)
    τ = Jᵀ F + C(q, q̇) q̇ + g(q) + b q̇ + (I − Jᵀ J̄ᵀ) τ₀ + τ_lim
    τ₀ = k_null (q_rest − q) − d_null q̇,  J̄ = M⁻¹ Jᵀ Λ  (dynamically consistent)

with Λ = (J M⁻¹ Jᵀ)⁻¹, e_f = f* − f_measured, D_t = 2ξ Λ^½ (Λ^-½ K_t Λ^-½)^½ Λ^½ (double
diagonalization on the in-plane block), d = 2ξ√(Λ k) on the other axes, b the URDF viscous
damping (compensated). Λ, the projector and the normal/rotational dampers depend on q only
and are refreshed every `refresh_every` steps (10 ms by default; q hardly moves in that time);
D_t is recomputed on a refresh and whenever K_t has moved by more than `damping_rtol` since
(0.5 %: the damping ratio is off by < 0.25 %); J, J̇q̇, C q̇ + g and the errors every 1 ms step,
from one forwardKinematics (q̈ = 0) + computeJointJacobians + nonLinearEffects (cheaper than
computeAllTerms, which also builds M, the centre of mass and the energies).

Speed: the controller's Pinocchio model is `rebased` on the paper frame, so poses, Jacobians
and accelerations come out in paper axes with no rotation per step; the tip pose is read from
views into Data; the torque is one product τ = A z + (C q̇ + g) with A = [Jᵀ | −k Nᵀ |
b − d Nᵀ | 0 | Nᵀ k q_rest] and z = [F + Λ(a_d − J̇q̇); q; q̇; q̈; 1] (stored transposed, A's
null-space blocks set on refresh). (q, q̇, q̈) are slots of z that the simulation integrates in
place, so the state is never copied in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from quill_services.controller.limits import LimitGains, LimitGuard
from quill_services.controller.pen_plane import PenPlane
from quill_services.controller.robot_model import RobotModel, rebased


@dataclass(frozen=True)
class ImpedanceGains:
    """Gains of the control law in the module docstring (SI units)."""

    k_normal: float = 1000.0  # N/m, normal axis when the pen is up
    k_rot: float = 30.0  # N·m/rad
    xi: float = 0.8  # in-plane damping ratio
    xi_normal: float = 1.0
    xi_rot: float = 0.8
    force_kp: float = 0.5  # 1
    force_ki: float = 20.0  # 1/s
    force_i_max: float = 5.0  # N, anti-windup bound of the integral term
    k_null: float = 10.0  # N·m/rad
    d_null: float = 1.0  # N·m·s/rad
    friction_ff: float = 0.15  # μ̂ of the friction feed-forward (0 disables it)
    friction_v_eps: float = 3.0e-3  # m/s
    refresh_every: int = 10  # steps between Λ / damping refreshes
    damping_rtol: float = 5e-3  # recompute D_t when K_t moved by more than this share
    compensate_viscous: bool = True


try:  # the bare LAPACK gufunc: np.linalg.inv minus ~5 µs of argument checks per call
    from numpy.linalg import _umath_linalg

    def _inv(a: np.ndarray) -> np.ndarray:
        """a⁻¹ for a square float64 matrix (NaN, not an exception, if singular)."""
        return _umath_linalg.inv(a, signature="d->d")

except ImportError:  # pragma: no cover - a NumPy without the private module
    _inv = np.linalg.inv


def _sqrt2(a: float, b: float, c: float) -> tuple[float, float, float]:
    """Principal square root of the SPD 2x2 [a b; b c]: (A + √det I) / √(tr + 2√det)."""
    s = math.sqrt(max(a * c - b * b, 0.0))
    t = math.sqrt(a + c + 2.0 * s)
    return (a + s) / t, b / t, (c + s) / t


def _mul2(x: tuple, y: tuple) -> tuple[float, float, float, float]:
    """Product of two symmetric 2x2 given as (a, b, c), as a general (m00, m01, m10, m11)."""
    return (
        x[0] * y[0] + x[1] * y[1],
        x[0] * y[1] + x[1] * y[2],
        x[1] * y[0] + x[2] * y[1],
        x[1] * y[1] + x[2] * y[2],
    )


def double_diag_damping(lam: tuple, k: tuple, xi: float) -> tuple[float, float, float]:
    """D = 2ξ S (S⁻¹ K S⁻¹)^½ S with S = Λ^½, for symmetric 2x2 (a, b, c) inputs."""
    s = _sqrt2(*lam)
    det = s[0] * s[2] - s[1] * s[1]
    si = (s[2] / det, -s[1] / det, s[0] / det)
    m = _mul2(si, k)  # S⁻¹ K
    mid = (  # (S⁻¹ K) S⁻¹, symmetric
        m[0] * si[0] + m[1] * si[1],
        0.5 * (m[0] * si[1] + m[1] * si[2] + m[2] * si[0] + m[3] * si[1]),
        m[2] * si[1] + m[3] * si[2],
    )
    r = _sqrt2(*mid)
    u = _mul2(s, r)
    d00 = u[0] * s[0] + u[1] * s[1]
    d01 = 0.5 * (u[0] * s[1] + u[1] * s[2] + u[2] * s[0] + u[3] * s[1])
    d11 = u[2] * s[1] + u[3] * s[2]
    return 2.0 * xi * d00, 2.0 * xi * d01, 2.0 * xi * d11


class ImpedanceController:
    """Holds the kinematic/dynamic state of one step; `sense` then `command` every step."""

    def __init__(
        self,
        robot: RobotModel,
        plane: PenPlane,
        paper_R_pen: np.ndarray,
        q_rest: np.ndarray,
        target_force_n: float,
        gains: ImpedanceGains | None = None,
        limit_gains: LimitGains | None = None,
    ) -> None:
        self.robot = robot
        self.model = rebased(robot.model, plane.world_T_paper.inverse())  # world := paper
        self.data = self.model.createData()
        self.fid = robot.pen_frame_id
        self.g = gains or ImpedanceGains()
        self.guard = LimitGuard(robot.limits, limit_gains or LimitGains())
        self.target_force = float(target_force_n)
        self.R_d = np.asarray(paper_R_pen, float).tolist()  # desired paper_R_pen
        self.kq_rest = self.g.k_null * np.asarray(q_rest, float)
        self.b = robot.viscous_damping.copy() if self.g.compensate_viscous else np.zeros(7)
        self.n = n = robot.nq
        self._frame = frame = self.data.oMf[self.fid]
        self._tip_p, self._tip_R = frame.translation, frame.rotation  # views into Data
        self.nle = self.data.nle  # view: C(q, q̇) q̇ + g(q) after nonLinearEffects
        # τ = A z + nle with z = [w; q; q̇; q̈; 1], w = F + Λ(a_d − J̇q̇) (module docstring)
        self.At = np.zeros((7 + 3 * n, n))  # Aᵀ: row blocks J, −k N, b − d N, 0, (Nᵀ k q_rest)ᵀ
        self.z = np.zeros(7 + 3 * n)
        self.z[-1] = 1.0
        self._w, self._u = self.z[:6], np.zeros(6)
        # the state slots of z: a caller that keeps (q, q̇, q̈) in these views saves the copies
        self.qva = self.z[6 : 6 + 3 * n]
        self.q, self.v, self.a = self.qva[:n], self.qva[n : 2 * n], self.qva[2 * n :]
        self._zero = np.zeros(n)
        self._eye, self._diag_b = np.eye(n), np.diag(self.b)
        self._check_every = self.guard.gains.check_every
        self.step_count = 0
        self.integral = 0.0
        self.force_mode = False
        self.last_fz = 0.0
        # filled by sense()
        self.J = np.zeros((6, n))  # pen Jacobian in paper axes
        self.p = [0.0, 0.0, 0.0]  # tip in paper frame, m
        self.xdot = [0.0] * 6  # tip twist in paper axes
        self.R_tip: list[list[float]] = np.eye(3).tolist()  # rows of paper_R_tip
        self._acc = pin.Motion.Zero()
        self.jdot_v = np.zeros(6)  # J̇ q̇ of the tip, paper axes (classical acceleration, q̈ = 0)
        self.Lam = np.eye(6)
        self.NT = np.eye(n)  # dynamically consistent null-space projector for torques
        self.Dxy = (0.0, 0.0, 0.0)
        self.d_z = 0.0
        self.d_rot = (0.0, 0.0, 0.0)
        self._k_used = (-1.0, -1.0, -1.0)

    def sense(self, q: np.ndarray, v: np.ndarray) -> None:
        """Kinematics and dynamics at (q, q̇): J, J̇q̇, C q̇ + g, tip pose; Λ, Nᵀ on refresh."""
        model, data, fid, lwa = self.model, self.data, self.fid, pin.LOCAL_WORLD_ALIGNED
        pin.forwardKinematics(model, data, q, v, self._zero)
        pin.computeJointJacobians(model, data)
        pin.nonLinearEffects(model, data, q, v)
        pin.updateFramePlacement(model, data, fid)
        self.J = J = pin.getFrameJacobian(model, data, fid, lwa)
        self.xdot = J.dot(v).tolist()
        self._acc = pin.getFrameClassicalAcceleration(model, data, fid, lwa)  # keeps the view alive
        self.jdot_v = self._acc.vector
        self.p = self._tip_p.tolist()
        self.R_tip = self._tip_R.tolist()
        step = self.step_count
        if step % self.g.refresh_every == 0:
            self._refresh_inertia(q)
        if step % self._check_every == 0:
            self.guard.update(step, q, v)

    def _refresh_inertia(self, q: np.ndarray) -> None:
        """Λ = (J M⁻¹ Jᵀ)⁻¹, Nᵀ = I − Jᵀ Λ J M⁻¹, the null-space blocks of Aᵀ, the damping."""
        g, n = self.g, self.n
        minv = pin.computeMinverse(self.model, self.data, q)
        jm = self.J.dot(minv)
        self.Lam = lam = _inv(jm.dot(self.J.T))
        self.NT = NT = self._eye - self.J.T.dot(lam.dot(jm))
        At = self.At  # row blocks of Aᵀ, written in place (contiguous rows)
        np.multiply(NT.T, -g.k_null, out=At[6 : 6 + n])
        np.multiply(NT.T, -g.d_null, out=At[6 + n : 6 + 2 * n])
        At[6 + n : 6 + 2 * n] += self._diag_b
        NT.dot(self.kq_rest, out=At[-1])
        l2, l3, l4, l5 = lam[2, 2], lam[3, 3], lam[4, 4], lam[5, 5]
        self.d_z = 2.0 * g.xi_normal * math.sqrt(max(l2, 0.0) * g.k_normal)
        c = 2.0 * g.xi_rot
        kr = g.k_rot
        self.d_rot = (
            c * math.sqrt(max(l3, 0.0) * kr),
            c * math.sqrt(max(l4, 0.0) * kr),
            c * math.sqrt(max(l5, 0.0) * kr),
        )
        self._k_used = (-1.0, -1.0, -1.0)  # force the in-plane damping to be recomputed

    def _inplane_damping(self, k: tuple[float, float, float]) -> tuple[float, float, float]:
        """D_t for K_t = k, reused while K_t stays within `damping_rtol` of the K it was for."""
        u = self._k_used
        tol = self.g.damping_rtol * (k[0] + k[2])
        if abs(k[0] - u[0]) + abs(k[1] - u[1]) + abs(k[2] - u[2]) > tol:
            lam = self.Lam
            self.Dxy = double_diag_damping(
                (lam[0, 0], 0.5 * (lam[0, 1] + lam[1, 0]), lam[1, 1]), k, self.g.xi
            )
            self._k_used = k
        return self.Dxy

    def command(
        self,
        q: np.ndarray,
        v: np.ndarray,
        pos_d: list[float],
        vel_d: list[float],
        acc_d: np.ndarray,
        k: tuple[float, float, float],
        force_on: bool,
        f_measured: float,
        dt: float,
    ) -> np.ndarray:
        """Joint torque (before saturation) for a reference in paper axes.

        pos_d, vel_d: 3 floats; acc_d: (6,) array [a_d; 0]; k: (kxx, kxy, kyy) N/m.
        """
        g, p, xd, z, w = self.g, self.p, self.xdot, self.z, self._w
        self.step_count += 1
        kxx, kxy, kyy = k
        dxx, dxy, dyy = self._inplane_damping(k)
        vxd, vyd, vzd = vel_d
        ex, ey = pos_d[0] - p[0], pos_d[1] - p[1]
        evx, evy = vxd - xd[0], vyd - xd[1]
        fx = kxx * ex + kxy * ey + dxx * evx + dxy * evy
        fy = kxy * ex + kyy * ey + dxy * evx + dyy * evy
        if force_on and g.friction_ff > 0.0:
            s = g.friction_ff * f_measured / math.sqrt(vxd * vxd + vyd * vyd + g.friction_v_eps**2)
            fx += s * vxd
            fy += s * vyd
        fz = self._normal(pos_d[2], vzd, force_on, f_measured, dt)
        ox, oy, oz = self._orientation_error()
        kr, (d3, d4, d5) = g.k_rot, self.d_rot
        np.subtract(acc_d, self.jdot_v, out=self._u)
        self.Lam.dot(self._u, out=w)
        w += (fx, fy, fz, kr * ox - d3 * xd[3], kr * oy - d4 * xd[4], kr * oz - d5 * xd[5])
        if q is not self.q:
            self.q[:] = q
        if v is not self.v:
            self.v[:] = v
        At = self.At
        At[:6] = self.J
        tau = z.dot(At)
        tau += self.nle
        if self.guard.active:
            tau += self.guard.torque(q, v)
        return tau

    def _orientation_error(self) -> tuple[float, float, float]:
        """e = ½ vee(R_e − R_eᵀ) = sin θ · axis with R_e = R_d R_tipᵀ (paper axes)."""
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = self.R_d
        # rows of paper_R_tip; (R_d R_tipᵀ)_ij = d_i · r_j
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.R_tip
        e21 = d20 * r10 + d21 * r11 + d22 * r12
        e12 = d10 * r20 + d11 * r21 + d12 * r22
        e02 = d00 * r20 + d01 * r21 + d02 * r22
        e20 = d20 * r00 + d21 * r01 + d22 * r02
        e10 = d10 * r00 + d11 * r01 + d12 * r02
        e01 = d00 * r10 + d01 * r11 + d02 * r12
        return 0.5 * (e21 - e12), 0.5 * (e02 - e20), 0.5 * (e10 - e01)

    def _normal(self, z_d: float, vz_d: float, force_on: bool, f_meas: float, dt: float) -> float:
        """Normal force command: force PI while force_on, position spring otherwise."""
        g, vz = self.g, self.xdot[2]
        if not force_on:
            self.force_mode = False
            fz = g.k_normal * (z_d - self.p[2]) + self.d_z * (vz_d - vz)
            self.last_fz = fz
            return fz
        e = self.target_force - f_meas
        if not self.force_mode:  # bumpless: continue from the last position-mode command
            self.force_mode = True
            self.integral = -self.last_fz - self.target_force - g.force_kp * e
        self.integral += g.force_ki * e * dt
        self.integral = min(max(self.integral, -g.force_i_max), g.force_i_max)
        u = self.target_force + g.force_kp * e + self.integral
        self.last_fz = -u - self.d_z * vz
        return self.last_fz
