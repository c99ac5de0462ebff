"""A session as a ROS 2 bag: rosbag2 folder, MCAP storage, CDR, standard messages.

``write_bag(events, folder)`` writes a new bag folder (``topics.TOPICS`` says what each
topic holds). Stamps are the session's: a device sample's ``t_ns``, an event's
``time_ns``, as the message's ``header.stamp`` and as its log time in the bag.

* ``/lfdlog/joy`` (``sensor_msgs/msg/Joy``): one per joystick sample, axes and buttons.
* ``/lfdlog/ee_pose`` (``geometry_msgs/msg/PoseStamped``): one per end-effector sample,
  orientation the identity (the task holds none).
* ``/lfdlog/joint_states`` (``sensor_msgs/msg/JointState``): one per joint sample.
* ``/lfdlog/demonstrations`` (``nav_msgs/msg/Path``): one per demonstration, stamped when
  it was recorded; its poses stamped with the demonstration's own sample times, counted
  back from that stamp (the last sample at the stamp).
* ``/lfdlog/reproductions`` (``nav_msgs/msg/Path``): per evaluation, the fitted model's
  reproduction from each grid point, in grid order, recomputed from the stored fit and
  checked against the evaluation (``lfdlog.reproductions``); a reproduction runs on a
  phase 0..1, not a time, so its poses carry the evaluation's stamp.
* ``/lfdlog/grid/outcomes`` (``visualization_msgs/msg/MarkerArray``): per evaluation, a
  sphere per grid point (namespace ``outcomes``, id = grid index), blue success, red failure.
* ``/lfdlog/grid/entropy`` (``visualization_msgs/msg/MarkerArray``): per entropy map, a
  flat cube per grid point (namespace ``entropy``, id = grid index) coloured on the
  formula's absolute scale, the entropy itself in ``text`` (Python ``repr``, exact).

Discards, phases, guidance and the other events are not in the bag (``lfdlog export``
as JSON lines has every event).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from learner.entropy import FORMULA_MAX
from learner.task import TaskSpec

from .. import __version__
from ..errors import InvalidInputError, OutputError
from ..events import (
    DemonstrationRecorded,
    EntropyMapComputed,
    Envelope,
    JointStateSampled,
    JoystickSampled,
    ModelFitted,
    PrimitiveFitted,
    PolicyEvaluated,
    RobotStateSampled,
    SessionStarted,
)
from ..mapping import header_task
from ..reproductions import reproduce, reproductions_agree
from .topics import BAG_VERSION, FRAME, TOPICS, stamp, typestore

BLUE, RED = (0.16, 0.43, 0.9, 1.0), (0.86, 0.2, 0.16, 1.0)


class _Messages:
    """Builds the standard messages (``rosbags`` classes) of one session."""

    def __init__(self) -> None:
        self.t = typestore().types

    def header(self, t_ns: int, frame: str = FRAME) -> Any:
        return self.t["std_msgs/msg/Header"](stamp=stamp(t_ns), frame_id=frame)

    def pose(self, xyz: Iterable[float], t_ns: int) -> Any:
        x = [float(v) for v in xyz] + [0.0] * 3
        T = self.t
        return T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t_ns),
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x[0], y=x[1], z=x[2]),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))

    def path(self, t_ns: int, poses: list[Any]) -> Any:
        return self.t["nav_msgs/msg/Path"](header=self.header(t_ns), poses=poses)

    def joy(self, t_ns: int, axes: Iterable[float], buttons: Iterable[int]) -> Any:
        return self.t["sensor_msgs/msg/Joy"](header=self.header(t_ns, ""), axes=np.asarray(list(axes), dtype=np.float32),
                                             buttons=np.asarray(list(buttons), dtype=np.int32))

    def joints(self, t_ns: int, name: tuple[str, ...], position: Iterable[float], velocity: Iterable[float]) -> Any:
        return self.t["sensor_msgs/msg/JointState"](header=self.header(t_ns, ""), name=list(name),
                                                    position=np.asarray(list(position), dtype=np.float64),
                                                    velocity=np.asarray(list(velocity), dtype=np.float64),
                                                    effort=np.zeros(0, dtype=np.float64))

    def marker(self, t_ns: int, ns: str, index: int, kind: int, xyz: np.ndarray, scale: tuple[float, float, float],
               colour: tuple[float, float, float, float], text: str = "") -> Any:
        T = self.t
        M = T["visualization_msgs/msg/Marker"]
        x = [float(v) for v in xyz] + [0.0] * 3
        return M(
            header=self.header(t_ns), ns=ns, id=index, type=kind, action=M.ADD,
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x[0], y=x[1], z=x[2]),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            scale=T["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
            color=T["std_msgs/msg/ColorRGBA"](r=colour[0], g=colour[1], b=colour[2], a=colour[3]),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=[], colors=[],
            texture_resource="", texture=T["sensor_msgs/msg/CompressedImage"](header=self.header(t_ns), format="", data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text=text, mesh_resource="", mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False,
        )

    def markers(self, markers: list[Any]) -> Any:
        return self.t["visualization_msgs/msg/MarkerArray"](markers=markers)


def heat(value: float) -> tuple[float, float, float, float]:
    """An entropy's colour, ``value`` in [0, 1] of the formula's maximum: dark blue to yellow."""
    v = min(1.0, max(0.0, value))
    return (v, 0.15 + 0.7 * v, 0.45 * (1.0 - v), 1.0)


def messages(events: Iterable[Envelope], warnings: list[str]) -> Iterable[tuple[str, int, Any]]:
    """``(topic, stamp in ns, message)`` of each bag message the events give, in order;
    a recomputed reproduction that is not the one scored is said in ``warnings``."""
    m = _Messages()
    task: TaskSpec | None = None
    header: SessionStarted | None = None
    models: dict[int, ModelFitted | PrimitiveFitted] = {}
    for e in events:
        if isinstance(e, SessionStarted):
            header, task = e, header_task(e)
        elif isinstance(e, JoystickSampled):
            for i, t in enumerate(e.t_ns):
                yield "/lfdlog/joy", t, m.joy(t, e.axes[i], e.buttons[i] if i < len(e.buttons) else ())
        elif isinstance(e, RobotStateSampled):
            for t, p in zip(e.t_ns, e.position):
                yield "/lfdlog/ee_pose", t, m.pose(p, t)
        elif isinstance(e, JointStateSampled):
            for i, t in enumerate(e.t_ns):
                yield "/lfdlog/joint_states", t, m.joints(t, e.name, e.position[i], e.velocity[i] if i < len(e.velocity) else ())
        elif isinstance(e, DemonstrationRecorded):
            last = e.samples[-1][0]
            poses = [m.pose(s[1:], e.time_ns - round((last - s[0]) * 1e9)) for s in e.samples]
            yield "/lfdlog/demonstrations", e.time_ns, m.path(e.time_ns, poses)
        elif isinstance(e, (ModelFitted, PrimitiveFitted)):
            models[e.seq] = e
        elif isinstance(e, PolicyEvaluated) and task is not None and header is not None:
            if e.model_seq in models:
                mean = reproduce(task, header.learner, models[e.model_seq])
                if not reproductions_agree(task, mean, e):
                    warnings.append(f"seq {e.seq}: the recomputed reproductions are not those the session scored "
                                    "(distances to the goal beyond the audit's tolerance, or other counts outside the workspace)")
                for traj in mean:
                    yield "/lfdlog/reproductions", e.time_ns, m.path(e.time_ns, [m.pose(p, e.time_ns) for p in traj])
            r = 0.3 * min(task.grid.spacing)
            pts = task.grid_points()
            yield "/lfdlog/grid/outcomes", e.time_ns, m.markers([
                m.marker(e.time_ns, "outcomes", i, 2, pts[i], (2 * r, 2 * r, 2 * r), BLUE if ok else RED) for i, ok in enumerate(e.success)])
        elif isinstance(e, EntropyMapComputed) and task is not None:
            dx, dy = task.grid.spacing[:2]
            top = FORMULA_MAX.get(e.formula, max(e.entropy, default=1.0) or 1.0)
            pts = task.grid_points()
            yield "/lfdlog/grid/entropy", e.time_ns, m.markers([
                m.marker(e.time_ns, "entropy", i, 1, pts[i], (dx, dy, 0.001), heat(h / top), repr(float(h))) for i, h in enumerate(e.entropy)])


def _default_qos() -> Any:
    """The QoS each topic is said to be offered with: ROS 2's default profile (keep last
    10, reliable, volatile; no deadline, lifespan or lease), so ``ros2 bag play`` has one."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


def write_bag(events: Iterable[Envelope], folder: Path, *, session_id: str = "", source_sha256: str = "") -> tuple[Counter[str], list[str]]:
    """Write ``events`` as a new rosbag2 folder ``folder`` (it must not exist; its
    writer makes it). Returns the messages per topic and the warnings (reproductions
    that could not be matched to their evaluation)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
    from rosbags.serde import SerdeError

    store = typestore()
    counts: Counter[str] = Counter()
    warnings: list[str] = []
    try:
        writer = Writer(folder, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        # zstd chunks inside the MCAP file (as ros2 bag's mcap storage writes them): any MCAP reader opens them.
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            writer.set_custom_data("lfdlog.tool_version", __version__)
            if session_id:
                writer.set_custom_data("lfdlog.session_id", session_id)
            if source_sha256:
                writer.set_custom_data("lfdlog.source_sha256", source_sha256)
            qos = [_default_qos()]
            conns = {topic: writer.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=qos) for topic, msgtype in TOPICS.items()}
            for topic, t_ns, msg in messages(events, warnings):
                writer.write(conns[topic], t_ns, store.serialize_cdr(msg, TOPICS[topic]))
                counts[topic] += 1
    except (WriterError, SerdeError) as exc:
        raise OutputError(f"the bag {folder} could not be written: {exc}") from None
    except InvalidInputError:
        raise
    return counts, warnings
