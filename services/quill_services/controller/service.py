"""The controller service: writes letters with the simulated Baxter arm, over Zenoh.

- `quill/controller/write`: queryable (WriteRequest → WriteResult; bad input → ErrorReply) and
  subscriber (a put of a WriteRequest is written too; its result is only published), both
  through the request/reply helper of quill.transport.rpc (an `Event` per write).
- `quill/controller/cancel`: queryable (CancelRequest → CancelReply): the write in progress
  lifts the pen and ends with fault `cancelled`; a write named by its request id that is
  still waiting (or not yet sent) is answered `cancelled` when its turn comes, unmoved.
- `quill/controller/state` (JointState), `quill/controller/pen` (PenState, with the
  commanded stiffness) every 10 ms of simulated time (100 Hz) and when an ink trace begins
  or ends (its first point goes out the step the pen touches, its last the step it lifts),
  `quill/controller/frames`
  (LinkFrames: the URDF's link poses from Pinocchio, frames.py) every 40 ms, and
  `quill/controller/robot` (RobotDescription: that URDF) at the start of every write,
  `quill/controller/ink` (InkChunk) when new ink was laid, `quill/controller/result`
  (WriteResult) after every write.

Pace (`controller_pace`, QUILL_CONTROLLER_PACE; `--realtime` forces `realtime`): the
simulation runs 8-19x faster than the arm would, so a recording of it would squeeze a 5 s
letter into 0.3-0.6 s. `auto` (the default) paces every write to the wall clock while a
recorder records (a liveliness token `quill/recorder/recording/<id>` is visible), so what is
recorded, and replayed, is the letter as long as the robot takes to write it, on the one clock
every other recorded message has (synthesis requests, events, corrections). Stamping the
robot's messages in simulated time instead would keep each letter's own duration but not the
session's: a letter would still be "written" in the recording after its result and the next
request. Paced samples also carry `stamp_ns`, their time on the robot's clock (the write's
start + t, as wall-clock ns), which the recorder takes as their log time: should the
simulation fall behind the wall clock (a loaded machine), a letter still lasts in the recording
exactly what it lasted for the robot. Without a recorder, writes run as fast as they simulate
(tests, benchmarks), with `stamp_ns` 0.
Rest: between writes the arm hovers 2 mm above where the next letter at the same placement
most likely begins (the mean start of the recent letters there; writer.py,
`WriterConfig.rest = "hover"`); the next write is planned from that pose and approaches its
first stroke at hover height, so its first ink comes ~0.1-0.25 s after the write starts (from the
ready pose 5 cm up at the sheet's centre it took ~2 s). The first write after start-up
still comes from the ready pose.
One arm: writes run one at a time on a worker thread; up to WRITE_QUEUE more wait their turn
and a write beyond that is answered `busy`. Letters and plans over the limits of
quill.messages.trajectory / writing_plan.PlanParams (`too_long`, `too_large`) are refused
before anything is sampled, so no request can hold the arm for long. On
SIGINT/SIGTERM a write in progress lifts the pen and ends with fault `aborted`. It is ready
when its liveliness token `quill/alive/controller` is visible.

Exactly-once: a write whose `request_id` (the client sets a uuid) is among the last
REMEMBERED_WRITES is not written again; it gets the first result (quill.transport.recent).
The client's part is never to re-send a write that reached a controller
(quill.transport.rpc.request), so a controller killed mid-letter and restarted does not
write that letter again.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections import OrderedDict

import zenoh
from quill import keys
from quill.config import Settings, load_settings
from quill.messages.base import MessageError
from quill.messages.controller import (
    CancelReply,
    CancelRequest,
    InkChunk,
    JointState,
    LinkFrames,
    PenState,
    WriteRequest,
    WriteResult,
)
from quill.transport import Endpoint, Outcome, ServiceRunner, WorkQueue

from quill_services.controller.faults import REFUSALS, Fault
from quill_services.controller.frames import LinkFrameTree, robot_description
from quill_services.controller.simulation import StepView
from quill_services.controller.writer import Writer, WriterConfig

SERVICE = "controller"
WRITE_QUEUE = 4  # writes waiting behind the one in progress; more are refused `busy`
REMEMBERED_WRITES = 1024  # request ids answered again with their first result
REMEMBERED_CANCELS = 1024  # ids of writes cancelled before their turn
FRAMES_EVERY = 4  # observer calls (10 ms each) per LinkFrames message
log = logging.getLogger("quill.controller")


class StatePublisher:
    """Observer of a write: publishes joint state, pen state, frames and new ink; may pace it
    to the wall clock (from the first step on: planning time is not eaten into the letter)."""

    def __init__(
        self,
        session: zenoh.Session,
        writer: Writer,
        request_id: str,
        stopping: threading.Event,
        realtime: bool = False,
        frames: LinkFrameTree | None = None,
        cancel: threading.Event | None = None,
    ) -> None:
        self.session, self.request_id, self.stopping = session, request_id, stopping
        self.cancel = cancel or threading.Event()
        self.names = list(writer.robot.joint_names)
        self.paper_mm = (writer.plane.width_mm, writer.plane.height_mm)
        self.realtime = realtime
        self.frames = frames
        self._calls = 0
        self._sent: dict[int, int] = {}  # ink stroke index -> points already published
        self._t0: float | None = None
        self._t0_ns = 0  # wall clock of the write's t = 0 (real time only)
        self._k_state = keys.controller("state")
        self._k_pen = keys.controller("pen")
        self._k_ink = keys.controller("ink")
        self._k_frames = keys.controller("frames")

    def __call__(self, view: StepView) -> bool:
        stamp = 0
        if self.realtime:
            if self._t0 is None:
                self._t0 = time.monotonic() - view.t
                self._t0_ns = time.time_ns() - round(view.t * 1e9)
            ahead = view.t - (time.monotonic() - self._t0)
            if ahead > 0:
                self.cancel.wait(ahead)
            stamp = self._t0_ns + round(view.t * 1e9)
        rid = self.request_id
        self.session.put(
            self._k_state,
            JointState(
                request_id=rid,
                stamp_ns=stamp,
                t=view.t,
                names=self.names,
                position=view.q.tolist(),
                velocity=view.v.tolist(),
                effort=view.tau.tolist(),
            ).to_json(),
        )
        x, y, z = view.tip_mm
        kxx, kxy, kyy = view.stiffness
        self.session.put(
            self._k_pen,
            PenState(
                request_id=rid,
                stamp_ns=stamp,
                t=view.t,
                x_mm=x,
                y_mm=y,
                z_mm=z,
                force_n=view.force_n,
                inking=view.inking,
                planned_down=view.planned_down,
                k_xx=kxx,
                k_xy=kxy,
                k_yy=kyy,
            ).to_json(),
        )
        self._publish_ink(view, stamp)
        if self.frames is not None and self._calls % FRAMES_EVERY == 0:
            first = self._calls == 0
            poses = self.frames.complete(view.q) if first else self.frames.moving(view.q)
            self.session.put(
                self._k_frames,
                LinkFrames(
                    request_id=rid,
                    stamp_ns=stamp,
                    t=view.t,
                    complete=first,
                    paper_mm=self.paper_mm,
                    frames=poses,
                ).to_json(),
            )
        self._calls += 1
        return self.stopping.is_set() or self.cancel.is_set()

    def _publish_ink(self, view: StepView, stamp: int) -> None:
        for idx, stroke in enumerate(view.ink.strokes):
            sent = self._sent.get(idx, 0)
            if len(stroke.x) > sent:
                self.session.put(
                    self._k_ink,
                    InkChunk(
                        request_id=self.request_id,
                        stamp_ns=stamp,
                        stroke=idx,
                        t=stroke.t[sent:],
                        x=stroke.x[sent:],
                        y=stroke.y[sent:],
                    ).to_json(),
                )
                self._sent[idx] = len(stroke.x)


class ControllerService:
    """Glue between the Writer and Zenoh (one instance per process)."""

    def __init__(
        self,
        session: zenoh.Session,
        writer: Writer,
        stopping: threading.Event,
        pace: str = "fast",
    ) -> None:
        self.session, self.writer, self.stopping = session, writer, stopping
        self.pace = pace
        self.recorders: set[str] = set()  # recording recorders seen (liveliness token keys)
        self.frames = LinkFrameTree(writer.robot, writer.plane)
        self.description = robot_description().to_json()
        self._lock = threading.Lock()  # one arm: one write at a time
        self._k_result = keys.controller("result")
        self._state = threading.Lock()  # guards the three fields below
        self._current: str | None = None  # request id of the write in progress
        self._cancel = threading.Event()  # set: stop the write in progress
        self._cancelled: OrderedDict[str, None] = OrderedDict()  # ids cancelled before their turn

    @property
    def realtime(self) -> bool:
        """Pace this write to the wall clock (module docstring)."""
        return self.pace == "realtime" or (self.pace == "auto" and bool(self.recorders))

    def on_recording(self, sample: zenoh.Sample) -> None:
        """Liveliness of `quill/recorder/recording/<id>` tokens: one per recording recorder."""
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            self.recorders.add(key)
        else:
            self.recorders.discard(key)
        log.info("%s: writes %s", key, "in real time" if self.realtime else "as fast as simulated")

    def write(self, request: WriteRequest) -> WriteResult:
        """Run one write, streaming state; publish and return the result."""
        with self._lock:
            rid = request.request_id
            with self._state:
                early = bool(rid) and rid in self._cancelled
                if early:
                    del self._cancelled[rid]
                self._current, cancel = rid, self._cancel
                cancel.clear()
            try:
                if early:
                    result = WriteResult(
                        request_id=rid,
                        char=request.trajectory.char,
                        ok=False,
                        fault=Fault.CANCELLED,
                        fault_detail="cancelled before its turn; the arm did not move",
                        stiffness=request.stiffness,
                        target_force_n=request.target_force_n,
                    )
                else:
                    self.session.put(keys.controller("robot"), self.description)
                    observer = StatePublisher(
                        self.session,
                        self.writer,
                        rid,
                        self.stopping,
                        self.realtime,
                        self.frames,
                        cancel,
                    )
                    result = self.writer.handle(request, observer=observer)
                    if cancel.is_set() and result.fault == Fault.ABORTED:
                        detail = "cancelled on request (quill/controller/cancel); pen lifted"
                        result = result.model_copy(
                            update={"fault": Fault.CANCELLED, "fault_detail": detail}
                        )
            finally:
                with self._state:
                    self._current = None
        if result.fault in REFUSALS:  # nothing moved: an error reply with the fault's code
            raise MessageError(str(result.fault), result.fault_detail)
        self.session.put(self._k_result, result.to_json())
        log.info(
            "wrote %r (%s): %s",
            request.trajectory.char,
            request.request_id,
            "ok" if result.ok else result.fault,
        )
        return result

    def on_query(self, request: WriteRequest, _key: str) -> WriteResult:
        return self.write(request)

    def on_cancel(self, request: CancelRequest, _key: str) -> CancelReply:
        """Stop the write in progress (or the one named, now or when its turn comes)."""
        rid = request.request_id
        with self._state:
            if self._current is not None and (not rid or rid == self._current):
                self._cancel.set()
                return CancelReply(request_id=self._current, state="running")
            if not rid:
                return CancelReply(state="idle")
            self._cancelled[rid] = None
            self._cancelled.move_to_end(rid)
            while len(self._cancelled) > REMEMBERED_CANCELS:
                self._cancelled.popitem(last=False)
        return CancelReply(request_id=rid, state="pending")

    def log_outcome(self, outcome: Outcome) -> None:
        """Log refusals too: a put has no reply to carry them."""
        if outcome.error is not None:
            error = outcome.error
            log.warning("write on %s refused: %s: %s", outcome.call.key, error.code, error.message)


def run(settings: Settings | None = None, *, realtime: bool = False) -> int:
    """Serve until SIGINT/SIGTERM (module docstring); `realtime` forces real-time pacing."""
    settings = settings or load_settings()
    # loads the model and checks the sheet before going on the network; between writes the
    # arm rests hovering above where the next letter most likely begins (writer.py)
    writer = Writer(config=WriterConfig(rest="hover"))
    pace = "realtime" if realtime else settings.controller_pace
    with ServiceRunner(SERVICE, settings, ready=False) as runner:
        session = runner.session
        svc = ControllerService(session, writer, runner.stopping, pace)
        recording = session.liveliness().declare_subscriber(
            keys.RECORDER_RECORDING_ALL, svc.on_recording, history=True
        )
        work = WorkQueue("controller-write", maxsize=WRITE_QUEUE, workers=1)
        key = keys.controller("write")
        writes = Endpoint(
            session,
            SERVICE,
            "write",
            svc.on_query,
            request_type=WriteRequest,
            work=work,
            on_outcome=svc.log_outcome,
            remember=REMEMBERED_WRITES,
        )
        cancels = Endpoint(session, SERVICE, "cancel", svc.on_cancel, request_type=CancelRequest)
        entities = [*writes.declare(key, puts=True), *cancels.declare(keys.controller("cancel"))]

        def close() -> None:
            for entity in [*entities, recording]:
                entity.undeclare()
            work.close(timeout=10.0)

        runner.add_closer(close)
        # A write makes tens of thousands of small lists and tuples (the plan as Python floats,
        # the trace); a full collection then walked the whole start-up heap (model, URDF,
        # modules) and held the first motion back by up to ~60 ms: that heap is never garbage.
        gc.freeze()
        runner.ready()
        print(
            f"controller: writing on {key} (sheet {writer.plane.width_mm:.0f} x "
            f"{writer.plane.height_mm:.0f} mm)",
            flush=True,
        )
        runner.wait()
    return 0
