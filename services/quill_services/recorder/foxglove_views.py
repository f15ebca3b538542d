"""Foxglove views of a recording: the sheet, ink and path, the arm's frames, force and stiffness.

Besides the JSON channels, the recorder writes channels in Foxglove's well-known schemas
(foxglove-sdk's `foxglove.messages`, protobuf encoded, schema = its FileDescriptorSet), derived
from the controller's messages as they are recorded, stamped with the same log time:

- `quill/foxglove/tf` (`foxglove.FrameTransforms`): from `quill.controller.LinkFrames`, the
  URDF's link frames (Pinocchio, computed in the controller where the robot model is) and
  `world` -> `paper`;
- `quill/foxglove/scene` (`foxglove.SceneUpdate`, frame `paper`, metres): entity `sheet` (the
  sheet's outline and a thin slab, from the first `LinkFrames` of a write), line strips of ink
  `ink/<request>/<stroke>/<n>` (one per `quill.controller.Ink` chunk, as it is laid) and
  `path/<request>` (the commanded path, from `quill.controller.WriteResult`);
- `quill/foxglove/plot` (`quill.PenPlot`, JSON): force and stiffness from each
  `quill.controller.PenState`, for Foxglove's Plot panel;
- `quill/foxglove/robot_description` (`std_msgs/String`, JSON `{"data": urdf}`): the URDF of
  `quill.controller.RobotDescription`, once per file and URDF, for a URDF layer to show the
  arm on the `FrameTransforms` (its link names are the frame names).

These channels carry `quill.derived: true` in their metadata: `quill replay` does not
republish them (the JSON channels they come from are replayed and derived again).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from quill import keys
from quill.messages.recorder import PenPlot

PAPER = "paper"
DERIVED = {"quill.derived": "true"}
MAX_TRACKED_WRITES = 8  # ink of this many recent writes is kept to redraw their entities
_INK = Color(r=0.08, g=0.12, b=0.35, a=1.0)
_PATH = Color(r=0.85, g=0.3, b=0.1, a=0.8)
_SHEET = Color(r=0.97, g=0.97, b=0.93, a=1.0)
_EDGE = Color(r=0.4, g=0.4, b=0.4, a=1.0)
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


STRING_SCHEMA = b'{"type": "object", "properties": {"data": {"type": "string"}}}'


@dataclass(frozen=True)
class RawJson:
    """A JSON message in a schema that is not quill's (e.g. ROS's `std_msgs/String`)."""

    schema_name: str
    schema: bytes
    payload: bytes


@dataclass
class View:
    """One derived message: its topic, and either a Foxglove message or a quill one (JSON)."""

    topic: str
    message: Any  # a foxglove.messages object (protobuf) or a quill Message (JSON)

    @property
    def protobuf(self) -> bool:
        return not hasattr(self.message, "to_json") and not isinstance(self.message, RawJson)


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _points(xs: list[float], ys: list[float], z: float = 0.0) -> list[Point3]:
    return [Point3(x=x / 1e3, y=y / 1e3, z=z) for x, y in zip(xs, ys, strict=False)]


def _strip(xs: list[float], ys: list[float], color: Color, width_mm: float) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY),
        thickness=width_mm / 1e3,
        scale_invariant=False,
        points=_points(xs, ys, 0.0005),
        color=color,
    )


@dataclass
class _Ink:
    """Per stroke of one write: its last ink point (mm) and the chunks seen."""

    last: dict[int, tuple[float, float]] = field(default_factory=dict)
    chunks: dict[int, int] = field(default_factory=dict)


class FoxgloveViews:
    """Turns recorded controller messages into Foxglove views; one instance per file."""

    def __init__(self) -> None:
        self._ink: OrderedDict[str, _Ink] = OrderedDict()
        self._sheet_mm: tuple[float, float] | None = None
        self._urdf = ""

    def derive(self, key: str, schema: str, obj: Any, log_ns: int) -> list[View]:
        """The views one recorded message gives (none for most)."""
        if not isinstance(obj, dict):
            return []
        try:
            if schema == "quill.controller.PenState":
                return [self._plot(obj)]
            if schema == "quill.controller.LinkFrames":
                return self._frames(obj, log_ns)
            if schema == "quill.controller.Ink":
                return [self._ink_view(obj, log_ns)]
            if schema == "quill.controller.WriteResult":
                return [self._path_view(obj, log_ns)]
            if schema == "quill.controller.RobotDescription" and obj["sha256"] != self._urdf:
                self._urdf = obj["sha256"]
                payload = json.dumps({"data": obj["urdf"]}).encode()
                robot = RawJson("std_msgs/String", STRING_SCHEMA, payload)
                return [View(keys.FOXGLOVE_TOPICS["robot"], robot)]
        except (KeyError, TypeError, ValueError):  # a shape the view does not know: no view
            return []
        return []

    def _plot(self, obj: dict) -> View:
        kxx, kxy, kyy = (float(obj.get(k, 0.0)) for k in ("k_xx", "k_xy", "k_yy"))
        mid, rad = (kxx + kyy) / 2, math.hypot((kxx - kyy) / 2, kxy)
        plot = PenPlot(
            request_id=str(obj.get("request_id", "")),
            t=float(obj["t"]),
            force_n=float(obj["force_n"]),
            inking=bool(obj["inking"]),
            k_xx=kxx,
            k_xy=kxy,
            k_yy=kyy,
            k_major=mid + rad,
            k_minor=mid - rad,
        )
        return View(keys.FOXGLOVE_TOPICS["plot"], plot)

    def _frames(self, obj: dict, log_ns: int) -> list[View]:
        stamp = _stamp(log_ns)
        transforms = [
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=f["parent"],
                child_frame_id=f["child"],
                translation=Vector3(x=f["xyz"][0], y=f["xyz"][1], z=f["xyz"][2]),
                rotation=Quaternion(x=f["quat"][0], y=f["quat"][1], z=f["quat"][2], w=f["quat"][3]),
            )
            for f in obj["frames"]
        ]
        out = [View(keys.FOXGLOVE_TOPICS["tf"], FrameTransforms(transforms=transforms))]
        paper = tuple(float(v) for v in obj.get("paper_mm", (0.0, 0.0)))
        if obj.get("complete") and paper[0] > 0 and paper != self._sheet_mm:
            self._sheet_mm = paper
            out.append(View(keys.FOXGLOVE_TOPICS["scene"], self._sheet(paper, stamp)))
        return out

    def _sheet(self, size_mm: tuple[float, float], stamp: Timestamp) -> SceneUpdate:
        w, h = size_mm
        outline = _strip([0.0, w, w, 0.0, 0.0], [0.0, 0.0, h, h, 0.0], _EDGE, 0.5)
        slab = CubePrimitive(
            pose=Pose(position=Vector3(x=w / 2e3, y=h / 2e3, z=-0.0005), orientation=_IDENTITY),
            size=Vector3(x=w / 1e3, y=h / 1e3, z=0.001),
            color=_SHEET,
        )
        entity = SceneEntity(
            timestamp=stamp, frame_id=PAPER, id="sheet", lines=[outline], cubes=[slab]
        )
        return SceneUpdate(entities=[entity])

    def _ink_view(self, obj: dict, log_ns: int) -> View:
        """Each ink chunk is one more entity (`ink/<request>/<stroke>/<n>`), joined to the
        stroke's previous chunk by its last point: the scene keeps them all, O(1) per chunk."""
        rid = str(obj.get("request_id", ""))
        ink = self._ink.get(rid)
        if ink is None:
            ink = self._ink[rid] = _Ink()
            while len(self._ink) > MAX_TRACKED_WRITES:
                self._ink.popitem(last=False)
        stroke = int(obj["stroke"])
        xs, ys = [float(v) for v in obj["x"]], [float(v) for v in obj["y"]]
        last = ink.last.get(stroke)
        if last is not None:
            xs, ys = [last[0], *xs], [last[1], *ys]
        n = ink.chunks[stroke] = ink.chunks.get(stroke, 0) + 1
        if xs:
            ink.last[stroke] = (xs[-1], ys[-1])
        lines = [_strip(xs, ys, _INK, 0.6)] if len(xs) >= 2 else []
        entity = SceneEntity(
            timestamp=_stamp(log_ns), frame_id=PAPER, id=f"ink/{rid}/{stroke}/{n}", lines=lines
        )
        return View(keys.FOXGLOVE_TOPICS["scene"], SceneUpdate(entities=[entity]))

    def _path_view(self, obj: dict, log_ns: int) -> View:
        rid = str(obj.get("request_id", ""))
        lines = [
            _strip(s["x"], s["y"], _PATH, 0.3)
            for s in obj.get("commanded") or []
            if len(s.get("x", ())) >= 2
        ]
        entity = SceneEntity(
            timestamp=_stamp(log_ns), frame_id=PAPER, id=f"path/{rid}", lines=lines
        )
        self._ink.pop(rid, None)
        return View(keys.FOXGLOVE_TOPICS["scene"], SceneUpdate(entities=[entity]))
