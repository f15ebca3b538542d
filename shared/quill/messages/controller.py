"""Controller messages: write request and result, pen state, joint state, ink.

Positions on the sheet are paper millimetres: x to the right, y up the page, origin at the
sheet's lower-left corner. Times are seconds of simulated time from the start of the write.
`stamp_ns` (state, pen, ink, frames) is the sample's time on the robot's clock as wall-clock
ns (the write's start + `t`) when the controller writes in real time, else 0; the recorder
uses it as the MCAP log time.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from quill.messages.base import Message
from quill.messages.trajectory import MAX_POINTS_PER_STROKE, StrokeMsg, Trajectory

__all__ = [
    "StiffnessMode",
    "MAX_SERIES",
    "Placement",
    "WriteRequest",
    "WriteResult",
    "CancelRequest",
    "CancelReply",
    "PenState",
    "JointState",
    "InkChunk",
    "FramePose",
    "LinkFrames",
    "MAX_URDF_CHARS",
    "RobotDescription",
]

STAMP_DOC = "robot time as wall-clock ns (write start + t) when paced in real time, else 0"
StiffnessMode = Literal["learned", "fixed"]
MAX_URDF_CHARS = 1_000_000
MAX_SERIES = 20_000


class Placement(BaseModel):
    """Where the letter goes: its origin (lower left) at (x_mm, y_mm) on the sheet.

    Scale: `height_mm` (the letter's bounding-box height on paper) when given, else
    `scale` (paper mm per trajectory mm). `slack_mm`: how far (in any direction) the
    controller may move the letter from there so that it begins nearer to where the pen is,
    and the pen reaches it sooner (0: exactly there); it stays on the sheet. The result's
    `placement` says where the letter went.
    """

    model_config = ConfigDict(extra="forbid")
    x_mm: float = Field(default=20.0, ge=0.0, le=1000.0)
    y_mm: float = Field(default=20.0, ge=0.0, le=1000.0)
    scale: float = Field(default=1.0, gt=0.0, le=50.0)
    height_mm: float | None = Field(default=None, gt=0.0, le=300.0)
    slack_mm: float = Field(default=0.0, ge=0.0, le=50.0)


class WriteRequest(Message):
    """Write `trajectory` on the sheet with learned or fixed in-plane stiffness."""

    SCHEMA = "quill.controller.WriteRequest"
    request_id: str = Field(default="", max_length=128)
    trajectory: Trajectory
    placement: Placement = Field(default_factory=Placement)
    stiffness: StiffnessMode = "learned"
    target_force_n: float = Field(default=2.0, gt=0.0, le=10.0)
    time_scale: float = Field(default=1.0, ge=0.2, le=10.0)  # > 1 writes more slowly


class WriteResult(Message):
    """What happened: ink, commanded path, force, tracking figures, fault (None if fine)."""

    SCHEMA = "quill.controller.WriteResult"
    request_id: str = ""
    char: str = ""
    ok: bool
    fault: str | None = None
    fault_detail: str = ""
    stiffness: StiffnessMode = "learned"
    target_force_n: float = 2.0
    ink: list[StrokeMsg] = Field(default_factory=list)  # paper mm, t from the write's start
    commanded: list[StrokeMsg] = Field(default_factory=list)  # pen-down reference, paper mm
    force_t: list[float] = Field(default_factory=list, max_length=MAX_SERIES)  # s, 100 Hz
    force_n: list[float] = Field(default_factory=list, max_length=MAX_SERIES)  # N
    ink_rms_mm: float | None = None
    ink_max_mm: float | None = None
    force_in_band_share: float | None = None  # pen-down time with |f − f*| <= 25 % f*
    ink_between_strokes_mm: float = 0.0
    torque_violations: int = 0  # applied torque beyond the URDF effort limit (always 0)
    torque_saturated_steps: int = 0  # steps whose command had to be clipped
    joint_limit_violations: int = 0  # steps with a joint outside its position/velocity limit
    time_scale: float = 1.0  # stroke clocks were slowed this much (asked, or forced by limits)
    duration_s: float = 0.0  # simulated
    wall_s: float = 0.0
    rtf: float = 0.0  # simulated / wall time
    step_us: float = 0.0  # wall time per 1 ms step
    warnings: list[str] = Field(default_factory=list)
    placement: Placement | None = None  # where the letter went (the asked one, within slack)


class CancelRequest(Message):
    """Cancel a write on `quill/controller/cancel`: the one with `request_id` (in progress or
    still waiting its turn), or with no id the write in progress. A cancelled write lifts the
    pen and ends with fault `cancelled`; one cancelled before its turn never moves the arm."""

    SCHEMA = "quill.controller.CancelRequest"
    request_id: str = Field(default="", max_length=128)


class CancelReply(Message):
    """`running`: the write in progress is being stopped; `pending`: a write with that id will
    not be written when its turn comes (if it ever arrives); `idle`: nothing to cancel."""

    SCHEMA = "quill.controller.CancelReply"
    request_id: str = Field(default="", max_length=128)
    state: Literal["running", "pending", "idle"]


class PenState(Message):
    """The pen tip: position on the sheet, height above it, normal force, ink on/off."""

    SCHEMA = "quill.controller.PenState"
    request_id: str = ""
    stamp_ns: int = Field(default=0, ge=0, description=STAMP_DOC)
    t: float
    x_mm: float
    y_mm: float
    z_mm: float  # height above the sheet (negative: pressing into it)
    force_n: float
    inking: bool
    planned_down: bool
    # commanded in-plane stiffness [[k_xx, k_xy], [k_xy, k_yy]], N/m (0: not given)
    k_xx: float = 0.0
    k_xy: float = 0.0
    k_yy: float = 0.0


class JointState(Message):
    """Right-arm joints: names, position rad, velocity rad/s, applied torque N·m."""

    SCHEMA = "quill.controller.JointState"
    request_id: str = ""
    stamp_ns: int = Field(default=0, ge=0, description=STAMP_DOC)
    t: float
    names: list[str] = Field(max_length=16)
    position: list[float] = Field(max_length=16)
    velocity: list[float] = Field(max_length=16)
    effort: list[float] = Field(max_length=16)


class InkChunk(Message):
    """Ink laid since the previous chunk, for stroke `stroke` (index among ink traces)."""

    SCHEMA = "quill.controller.Ink"
    request_id: str = ""
    stamp_ns: int = Field(default=0, ge=0, description=STAMP_DOC)
    stroke: int = Field(ge=0)
    t: list[float] = Field(max_length=MAX_POINTS_PER_STROKE)
    x: list[float] = Field(max_length=MAX_POINTS_PER_STROKE)
    y: list[float] = Field(max_length=MAX_POINTS_PER_STROKE)


class FramePose(BaseModel):
    """`parent_T_child`: translation m, rotation quaternion (x, y, z, w)."""

    model_config = ConfigDict(extra="forbid")
    parent: str = Field(max_length=128)
    child: str = Field(max_length=128)
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]


class LinkFrames(Message):
    """The arm's link frames (Pinocchio forward kinematics of the URDF), as parent-child poses.

    `quill/controller/frames` at 25 Hz of robot time while writing. The first message of a
    write has every link (`complete`: the fixed ones too) plus `world` -> `paper` (the sheet's
    lower-left corner, x right, y up, z out of the sheet) of size `paper_mm`; later ones only
    the links that move. `t` is seconds of robot time from the write's start.
    """

    SCHEMA = "quill.controller.LinkFrames"
    request_id: str = ""
    stamp_ns: int = Field(default=0, ge=0, description=STAMP_DOC)
    t: float
    complete: bool = False
    paper_mm: tuple[float, float] = (0.0, 0.0)
    frames: list[FramePose] = Field(max_length=256)


class RobotDescription(Message):
    """The URDF the controller's Pinocchio model is built from (`quill/controller/robot`, at
    the start of every write), so a recording can show the arm: its link names are the
    `LinkFrames` frame names."""

    SCHEMA = "quill.controller.RobotDescription"
    name: str = Field(max_length=128)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    urdf: str = Field(max_length=MAX_URDF_CHARS)
