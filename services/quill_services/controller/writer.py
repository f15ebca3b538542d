"""`Writer`: the arm, the sheet and the controller together; `write(trajectory)` → outcome.

Start-up: load the model, check the sheet (refuses an unreachable one), solve the ready pose.
Each write: plan from where the arm is → pre-move reachability check (sheet bounds + IK along
the plan, a point at least every `ik_check_every_mm` of pen travel) → simulate from rest there
→ figures. Faults end the write with a code, never an exception.

Where the arm rests (`WriterConfig.rest`): "hover" (the controller service's) ends every write
`PlanParams.rest_height_m` (2 mm) above where the next letter at the same placement will most
likely begin: the mean of where the last `rest_memory` letters began relative to their
placements' origins (this one included; the first letter's own start after start-up), put at
this letter's origin and kept inside its bounding box (so on the sheet). The arm's joints stay
as the simulation left them, and the next write starts from there: it is planned from that
pose, and a letter begun within `hover_reach_m` of it is approached directly at hover height
and landed on (writing_plan.approach) instead of from the ready pose 5 cm up at the sheet's
centre (~2 s of approach). The tablet writes its letters at one place, and letters begin all
over it (an a at the top right of its bowl, a b at the top of its stem, or not): from the mean
start the pen slides ~15 mm (p50, a and b alternating) instead of ~25 from the last start.
"ready" (the default of a Writer made in-process: benches, tests, `quill write`) returns to
the ready pose after every write, so that every write starts the same way whatever
was written before (paired comparisons stay paired).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from quill.messages.controller import (
    MAX_SERIES,
    Placement,
    StiffnessMode,
    WriteRequest,
    WriteResult,
)
from quill.messages.trajectory import MAX_POINTS_PER_STROKE, StrokeMsg, Trajectory

from quill_services.controller.contact import ContactParams
from quill_services.controller.disturbance import Disturbance, DisturbanceParams, realize
from quill_services.controller.faults import Fault, FaultLimits
from quill_services.controller.ik import solve_ik, solve_ik_path
from quill_services.controller.impedance import ImpedanceController, ImpedanceGains
from quill_services.controller.ink import InkRecorder
from quill_services.controller.metrics import (
    WriteMetrics,
    coverage_share,
    force_in_band_share,
    ink_errors_mm,
)
from quill_services.controller.pen_plane import PenPlane, PlaneCheck, check_plane, default_plane
from quill_services.controller.robot_model import RobotModel, load_baxter_right_arm
from quill_services.controller.simulation import Observer, SimOutcome, simulate
from quill_services.controller.stiffness import StiffnessParams
from quill_services.controller.writing_plan import (
    PlanError,
    PlanParams,
    Sheet,
    WritingPlan,
    build_plan,
    letter_box_m,
    letter_start_m,
    moved_toward,
)


@dataclass
class WriteOutcome:
    """Everything about one write: plan, simulation, ink (paper mm), figures, fault."""

    request_id: str
    stiffness: StiffnessMode
    target_force_n: float
    plan: WritingPlan | None
    sim: SimOutcome | None
    fault: str | None
    fault_detail: str
    metrics: WriteMetrics = field(default_factory=WriteMetrics)
    warnings: list[str] = field(default_factory=list)
    char: str = ""
    disturbance: Disturbance | None = None  # what was applied (None: an undisturbed write)

    @property
    def ok(self) -> bool:
        return self.fault is None

    @property
    def ink_strokes_mm(self) -> list[np.ndarray]:
        """Ink traces, each (n, 2) paper mm."""
        if self.sim is None:
            return []
        return [np.column_stack([s.x, s.y]) for s in self.sim.ink.strokes]

    def to_message(self) -> WriteResult:
        """The wire form: force and commanded path at 100 Hz, 1-point ink traces dropped."""
        m = self.metrics
        ink, commanded, ft, fn = [], [], [], []
        if self.sim is not None:
            for s in self.sim.ink.strokes:
                if len(s.x) >= 2:
                    k = _stride(len(s.x), 1)
                    ink.append(StrokeMsg(t=s.t[::k], x=s.x[::k], y=s.y[::k]))
            k = _stride(len(self.sim.log.t), 10, MAX_SERIES)
            ft = self.sim.log.t[::k].round(4).tolist()
            fn = self.sim.log.force[::k].round(4).tolist()
        if self.plan is not None:
            plan = self.plan
            finite = np.isfinite(plan.pos[:, :2]).all(axis=1)
            for i in range(int(plan.stroke.max(initial=-1)) + 1):
                idx = np.flatnonzero((plan.stroke == i) & finite)
                idx = idx[:: _stride(len(idx), 10)]
                if len(idx) >= 2:
                    xy = plan.pos[idx, :2] * 1e3
                    commanded.append(StrokeMsg.from_arrays(plan.t[idx], xy[:, 0], xy[:, 1]))
        return WriteResult(
            request_id=self.request_id,
            char=self.char,
            ok=self.ok,
            fault=self.fault,
            fault_detail=self.fault_detail,
            stiffness=self.stiffness,
            target_force_n=self.target_force_n,
            ink=ink,
            commanded=commanded,
            force_t=ft,
            force_n=fn,
            ink_rms_mm=m.ink_rms_mm,
            ink_max_mm=m.ink_max_mm,
            force_in_band_share=m.force_in_band_share,
            ink_between_strokes_mm=m.ink_between_strokes_mm,
            torque_violations=m.torque_violations,
            torque_saturated_steps=m.torque_saturated_steps,
            joint_limit_violations=m.joint_limit_violations,
            duration_s=m.duration_s,
            wall_s=m.wall_s,
            rtf=m.rtf,
            step_us=m.step_us,
            warnings=self.warnings,
            time_scale=self.plan.time_scale if self.plan is not None else 1.0,
            placement=self.plan.placement if self.plan is not None else None,
        )


def _stride(n: int, at_least: int, cap: int = MAX_POINTS_PER_STROKE) -> int:
    """Every how many samples to keep so that n samples fit in `cap` (and at least every k-th)."""
    return max(at_least, -(-n // cap))


@dataclass(frozen=True)
class WriterConfig:
    """All tunables of a write, grouped by the module that uses them."""

    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    stiffness: StiffnessParams = field(default_factory=StiffnessParams)
    plan: PlanParams = field(default_factory=PlanParams)
    contact: ContactParams = field(default_factory=ContactParams)
    faults: FaultLimits = field(default_factory=FaultLimits)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)  # off
    ink_threshold_n: float = 0.5
    sheet_margin_mm: float = 2.0
    rest: str = "ready"  # or "hover" (the service's): where the arm waits between writes
    rest_memory: int = 16  # hover: over how many recent letters' starts it rests (module doc)
    ik_check_every_mm: float = 3.0  # pen travel (3-D) between two points the IK check solves
    ik_check_tol: float = 1e-4  # its IK's error norm (m, rad), from a first-order prediction
    ik_min_joint_margin: float = 0.05
    ik_max_position_cond: float = 15.0


class Writer:
    """One simulated arm at one sheet; `write` may be called many times (not concurrently)."""

    def __init__(
        self,
        robot: RobotModel | None = None,
        plane: PenPlane | None = None,
        config: WriterConfig | None = None,
    ) -> None:
        self.robot = robot or load_baxter_right_arm()
        self.plane = plane or default_plane()
        self.config = config or WriterConfig()
        self.check: PlaneCheck = check_plane(self.robot, self.plane)  # raises PlaneUnreachable
        self.ready_mm = (self.plane.width_mm / 2, self.plane.height_mm / 2)
        ready = self.check.world_T_pen(self.plane, *self.ready_mm, self.config.plan.ready_height_m)
        res = solve_ik(self.robot, ready, self.check.q_centre)
        if not res.success:  # cannot happen after check_plane passed at 0.03 m; be explicit
            raise RuntimeError(f"no IK for the ready pose (error {res.error:.3g})")
        self.q_ready = res.q
        self.ready_m = self._paper_m(res.q)  # the ready pose's pen tip, paper frame m
        self._data = self.robot.data()  # the IK check's (writes run one at a time)
        self.q_now = res.q.copy()  # where the arm is now (at rest): it starts at the ready pose
        self.pen_m = self._paper_m(res.q)  # its pen tip, paper frame m
        # where recent letters began, relative to their placement's origin (paper m)
        self.starts: deque[np.ndarray] = deque(maxlen=max(self.config.rest_memory, 1))

    def _paper_m(self, q: np.ndarray) -> np.ndarray:
        """The pen tip of joints q in the paper frame, m."""
        world = self.robot.world_T_pen(q).translation
        T = self.plane.world_T_paper
        return T.rotation.T @ (world - T.translation)

    def rest_at(self, q: np.ndarray) -> None:
        """The arm is at rest at joints q (a write ended there, or a test puts it there)."""
        self.q_now = np.asarray(q, dtype=float).copy()
        self.pen_m = self._paper_m(self.q_now)

    def handle(self, request: WriteRequest, observer: Observer | None = None) -> WriteResult:
        """Serve a WriteRequest: the same as `write`, as a WriteResult message."""
        return self.write(
            request.trajectory,
            request.placement,
            request.stiffness,
            request.target_force_n,
            time_scale=request.time_scale,
            request_id=request.request_id,
            observer=observer,
        ).to_message()

    def plan(
        self,
        trajectory: Trajectory,
        placement: Placement | None = None,
        stiffness: StiffnessMode = "learned",
        target_force_n: float = 2.0,
        time_scale: float = 1.0,
        fixed_k: float | None = None,
    ) -> WritingPlan:
        """The 1 kHz reference for a letter from where the arm is now, ending where it will
        rest (raises PlanError); fixed_k overrides the fixed K. A placement with `slack_mm`
        is moved within it toward the pen (`plan.placement` is where the letter goes)."""
        cfg = self.config
        sp = cfg.stiffness if fixed_k is None else replace(cfg.stiffness, fixed=fixed_k)
        asked = placement or Placement()
        pp = replace(cfg.plan, press_stiffness=cfg.gains.k_normal)
        hover = cfg.rest == "hover"
        sheet = Sheet(self.plane.width_mm, self.plane.height_mm, cfg.sheet_margin_mm)
        placement = moved_toward(trajectory, asked, self.pen_m if hover else self.ready_m, sheet)
        plan = build_plan(
            trajectory,
            placement,
            stiffness,
            target_force_n,
            ready_mm=self.ready_mm,
            time_scale=time_scale,
            params=pp,
            stiffness_params=sp,
            sheet=sheet,
            start=self.pen_m if hover else None,
            rest=self.rest_m(trajectory, asked, placement) if hover else None,
        )
        plan.q_start = self.q_now.copy() if hover else self.q_ready.copy()
        return plan

    def rest_m(
        self, trajectory: Trajectory, placement: Placement, written: Placement | None = None
    ) -> np.ndarray:
        """Where the arm rests after writing this letter: `rest_height_m` above where the next
        letter at this placement will most likely begin (module docstring), inside the box of
        the letter as `written` (moved within its slack; default: at `placement`)."""
        origin = np.array([placement.x_mm, placement.y_mm]) / 1e3
        recent = list(self.starts)[max(len(self.starts) - self.config.rest_memory + 1, 0) :]
        mean = np.mean([*recent, self._start_offset(trajectory, placement)], axis=0)
        lo, hi = letter_box_m(trajectory, written or placement)
        xy = np.clip(origin + mean, lo, hi)
        return np.array([xy[0], xy[1], self.config.plan.rest_height_m])

    def remember_start(self, trajectory: Trajectory, placement: Placement) -> None:
        """Note where this letter began relative to its placement (for `rest_m`)."""
        self.starts.append(self._start_offset(trajectory, placement))

    @staticmethod
    def _start_offset(trajectory: Trajectory, placement: Placement) -> np.ndarray:
        """Where the letter begins relative to its placement's origin, (x, y) m."""
        return letter_start_m(trajectory, placement)[:2] - [
            placement.x_mm / 1e3,
            placement.y_mm / 1e3,
        ]

    def write(
        self,
        trajectory: Trajectory,
        placement: Placement | None = None,
        stiffness: StiffnessMode = "learned",
        target_force_n: float = 2.0,
        *,
        time_scale: float = 1.0,
        request_id: str = "",
        observer: Observer | None = None,
        fixed_k: float | None = None,
        disturbance: DisturbanceParams | None = None,
    ) -> WriteOutcome:
        """Plan, check, simulate and measure one letter; a fault is a result, not a raise.

        fixed_k: N/m of the fixed mode (None: the configured one); disturbance: overrides the
        configured (by default: none) disturbance for this write.
        """

        def refused(code: str, detail: str, plan: WritingPlan | None = None) -> WriteOutcome:
            return WriteOutcome(
                request_id,
                stiffness,
                target_force_n,
                plan,
                None,
                code,
                detail,
                char=trajectory.char,
            )

        try:
            plan = self.plan(trajectory, placement, stiffness, target_force_n, time_scale, fixed_k)
        except PlanError as exc:
            if exc.code in (Fault.TOO_LONG, Fault.TOO_LARGE):
                return refused(Fault(exc.code), str(exc))
            if exc.code == "off_sheet":
                return refused(Fault.UNREACHABLE, str(exc))
            return refused(Fault.BAD_REQUEST, f"{exc.code}: {exc}")
        problem = self.check_reachable(plan)
        if problem:
            return refused(Fault.UNREACHABLE, problem, plan)
        out = self.run(
            plan,
            request_id=request_id,
            stiffness=stiffness,
            observer=observer,
            disturbance=disturbance,
        )
        out.char = trajectory.char
        if self.config.rest == "hover":
            self.remember_start(trajectory, placement or Placement())
        return out

    def run(
        self,
        plan: WritingPlan,
        *,
        request_id: str = "",
        stiffness: StiffnessMode = "learned",
        observer: Observer | None = None,
        disturbance: DisturbanceParams | None = None,
    ) -> WriteOutcome:
        """Simulate an already-checked plan from its start pose (at rest) and measure it;
        the arm then rests where the simulation left it."""
        cfg = self.config
        dist = realize(plan, cfg.disturbance if disturbance is None else disturbance)
        ctrl = ImpedanceController(
            self.robot,
            self.plane,
            self.check.paper_R_pen,
            self.check.q_centre,
            plan.target_force_n,
            cfg.gains,
        )
        q0 = self.q_ready if plan.q_start is None else plan.q_start
        sim = simulate(
            self.robot,
            plan,
            ctrl,
            q0,
            contact=cfg.contact,
            ink=InkRecorder(cfg.ink_threshold_n),
            faults=cfg.faults,
            observer=observer,
            disturbance=dist,
        )
        out = WriteOutcome(
            request_id,
            stiffness,
            plan.target_force_n,
            plan,
            sim,
            None if sim.fault is None else str(sim.fault),
            sim.fault_detail,
            warnings=list(plan.warnings),
            disturbance=dist,
        )
        out.metrics = measure(plan, sim)
        if cfg.rest == "hover" and sim.steps and np.isfinite(sim.log.q[-1]).all():
            self.rest_at(sim.log.q[-1])
        return out

    def check_reachable(self, plan: WritingPlan) -> str:
        """'' if the plan stays on the sheet and IK follows it; else what is wrong."""
        cfg = self.config
        xy_mm = plan.pos[:, :2] * 1e3
        if not self.plane.contains_mm(xy_mm[:, 0], xy_mm[:, 1], cfg.sheet_margin_mm):
            lo, hi = xy_mm.min(0), xy_mm.max(0)
            return (
                f"the letter spans x {lo[0]:.1f}..{hi[0]:.1f} mm, y {lo[1]:.1f}..{hi[1]:.1f} mm "
                f"but the sheet is {self.plane.width_mm:.0f} x {self.plane.height_mm:.0f} mm "
                f"(keep {cfg.sheet_margin_mm} mm from the edges); change the placement"
            )
        q = self.q_ready if plan.q_start is None else plan.q_start
        R = self.plane.world_T_paper.rotation @ self.check.paper_R_pen
        idx = check_points(plan.pos, cfg.ik_check_every_mm / 1e3)
        world = self.plane.paper_to_world(plan.pos[idx])
        # each point from the last solution plus its first-order prediction J⁺ Δp
        path = solve_ik_path(
            self.robot, R, world, q, data=self._data, max_iter=50, tol=cfg.ik_check_tol
        )
        failed = path.failed
        # joint margins and conditioning of every solved point at once; the first fault wins
        lim = self.robot.limits
        if len(path.q):
            Q = path.q
            margin = np.minimum(Q - lim.q_min, lim.q_max - Q).min(axis=1)
            sv = np.linalg.svd(path.jacobian, compute_uv=False)
            bad_margin = np.flatnonzero(margin < cfg.ik_min_joint_margin)
            bad_cond = np.flatnonzero(sv[:, 0] > cfg.ik_max_position_cond * sv[:, -1])
            first = min([*bad_margin[:1].tolist(), *bad_cond[:1].tolist()], default=None)
            if first is not None:
                t = plan.t[idx[first]]
                if first in bad_margin[:1]:
                    return (
                        f"at t = {t:.2f} s a joint comes within {margin[first]:.3f} rad of its "
                        "limit"
                    )
                return f"at t = {t:.2f} s the arm is near a singularity"
        if failed is not None:
            i = idx[failed]
            x, y, _z = plan.pos[i]
            return f"no IK at t = {plan.t[i]:.2f} s (paper {x * 1e3:.1f}, {y * 1e3:.1f} mm)"
        return ""


def check_points(pos: np.ndarray, every_m: float) -> np.ndarray:
    """Indices of the plan rows the IK check solves: the first, the first row after every
    `every_m` of pen travel (3-D path length), and the last; a still pen adds none."""
    if len(pos) == 0:
        return np.zeros(0, dtype=int)
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    bins = np.floor(travel / max(every_m, 1e-6))
    first = np.flatnonzero(np.diff(bins, prepend=-1.0) > 0)
    return np.union1d(first, [len(pos) - 1])


def measure(plan: WritingPlan, sim: SimOutcome) -> WriteMetrics:
    """The figures of a write (metrics.py), plus counts and timing."""
    commanded = plan.commanded_strokes_mm()
    cmd = np.concatenate(commanded) if commanded else np.zeros((0, 2))
    ink = sim.ink.points_mm()
    errs = ink_errors_mm(ink, cmd)
    duration = sim.steps * plan.dt
    log = sim.log
    return WriteMetrics(
        ink_rms_mm=None if errs is None else errs[0],
        ink_max_mm=None if errs is None else errs[1],
        ink_coverage_share=coverage_share(ink, cmd),
        force_in_band_share=force_in_band_share(log.force, log.force_on, plan.target_force_n),
        force_mean_down_n=float(np.mean(log.force[log.force_on])) if log.force_on.any() else None,
        ink_between_strokes_mm=sim.ink.between_strokes_mm,
        torque_violations=sim.torque_violations,
        torque_saturated_steps=sim.torque_saturated_steps,
        joint_limit_violations=sim.joint_limit_violations,
        duration_s=duration,
        wall_s=sim.wall_s,
        rtf=duration / sim.wall_s if sim.wall_s > 0 else 0.0,
        step_us=sim.wall_s / max(sim.steps, 1) * 1e6,
        step_us_cpu=sim.cpu_s / max(sim.steps, 1) * 1e6,
    )


_DEFAULT: Writer | None = None


def write(
    trajectory: Trajectory,
    placement: Placement | None = None,
    stiffness: StiffnessMode = "learned",
    target_force_n: float = 2.0,
    **kw,
) -> WriteOutcome:
    """Write with a process-wide default Writer (Baxter, default sheet), built on first use."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Writer()
    return _DEFAULT.write(trajectory, placement, stiffness, target_force_n, **kw)
