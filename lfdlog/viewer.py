"""The Rerun visualiser of sessions (the only module that imports rerun).

``SessionLogger`` turns session events, from a file or a live stream, into a Rerun
recording (one per session, ``recording_id`` = session id):

* ``maze/*`` (static): workspace outline, walls, start zone, test grid, goal;
* ``demos/<id>``: each demonstration as a line strip, coloured by source (cleared when
  the demo is discarded);
* ``grid/outcome``: success (blue) or failure (red) per grid point, as on the headset;
  ``grid/reproductions``: the model's reproduced trajectory from every grid point
  (recomputed from the stored model and checked against the stored digest);
* ``guidance/entropy``: the entropy heatmap over the grid; ``guidance/suggestion``: the
  suggested next point; ``model/components``: the GMM components as covariance ellipses
  in the global frame (seen from the middle of the test grid);
* ``metrics/*``: number of demos, efficacy, efficiency, maximum entropy; ``events``: a
  text log of every event but the device sample batches; ``devices/*``: joystick and
  robot samples (sent in column blocks with ``send_columns``).

Timelines: ``seq`` (the event sequence) and ``time`` (wall clock), so scrubbing to a seq
shows what ``fold`` gives at that seq.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from learner.gaussians import product_of_gaussians
from learner.scoring import situation_frames
from learner.task import Ball, Box, TaskSpec, task_from_dict

from .codec import trajectories_digest
from .mapping import tpgmm
from .events import (
    DemonstrationDiscarded,
    DemonstrationRecorded,
    EntropyMapComputed,
    Envelope,
    GuidanceSuggested,
    JoystickSampled,
    ModelFitted,
    PhaseChanged,
    PolicyEvaluated,
    RobotStateSampled,
    SessionEnded,
    SessionStarted,
)

APP_ID = "lfdlog"
BLUE, RED = (40, 110, 230), (220, 50, 40)
SOURCE_COLOURS = {"planner": (60, 170, 90), "expert": (240, 160, 30), "human": (170, 80, 200), "simulated": (120, 120, 120)}


def heat_colours(values: np.ndarray) -> np.ndarray:
    """A perceptual dark-blue -> yellow scale (viridis-like) for values in [0, 1]."""
    stops = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)
    v = np.clip(np.nan_to_num(values), 0.0, 1.0) * (len(stops) - 1)
    i = np.minimum(v.astype(int), len(stops) - 2)
    f = (v - i)[:, None]
    return ((1 - f) * stops[i] + f * stops[i + 1]).astype(np.uint8)


def _rect(lower, upper) -> np.ndarray:
    (x0, y0), (x1, y1) = lower[:2], upper[:2]
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])


def _outline(ob) -> np.ndarray:
    if isinstance(ob, Box):
        hx, hy = 0.5 * np.asarray(ob.size[:2])
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
        c, s = np.cos(ob.yaw), np.sin(ob.yaw)
        return corners @ np.array([[c, s], [-s, c]]) + np.asarray(ob.center[:2])
    if isinstance(ob, Ball):
        a = np.linspace(0, 2 * np.pi, 41)
        return np.column_stack([np.cos(a), np.sin(a)]) * ob.radius + np.asarray(ob.center[:2])
    raise ValueError(f"cannot draw obstacle kind {ob.kind!r}")  # pragma: no cover


def default_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="maze", origin="/", contents=["/maze/**", "/demos/**", "/grid/**", "/guidance/**", "/model/**"]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="metrics", origin="/metrics"),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[1, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class SessionLogger:
    """Logs one session's events into ``recording`` (make it with ``recording_for``)."""

    def __init__(self, recording: rr.RecordingStream, show_reproductions: bool = True, sample_block: int = 20_000) -> None:
        self.rec = recording
        self.task: TaskSpec | None = None
        self.method = "gmr_then_product"  # the session's reproduction order, from its header
        self.show_reproductions = show_reproductions
        self.models: dict[int, ModelFitted] = {}
        self.warnings: list[str] = []
        # Device samples are sent in blocks of columns (one send_columns call per block):
        # a row-by-row log call costs ~40 us, a sample here ~0.1 us.
        self.sample_block = sample_block
        self._samples: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        self._n_buffered = 0

    # ------------------------------------------------------------------ static

    def _log_task(self, task: TaskSpec) -> None:
        rec = self.rec
        ws = task.workspace
        rec.log("maze/workspace", rr.LineStrips2D([_rect(ws.lower, ws.upper)], colors=[(200, 200, 200)]), static=True)
        if task.obstacles:
            rec.log("maze/walls", rr.LineStrips2D([_outline(ob) for ob in task.obstacles], colors=[(30, 30, 30)], radii=0.002), static=True)
        g = task.grid
        rec.log(f"maze/{task.grid_varies}_zone", rr.LineStrips2D([_rect(g.lower, g.upper)], colors=[(120, 120, 200)]), static=True)
        pts = task.grid_points()[:, :2]
        rec.log("maze/grid", rr.Points2D(pts, radii=0.002, colors=[(150, 150, 150)]), static=True)
        fixed = (task.goal if task.grid_varies == "start" else task.start).points()[:, :2]
        rec.log("maze/goal" if task.grid_varies == "start" else "maze/start", rr.Points2D(fixed, radii=0.01, colors=[(20, 160, 60)]), static=True)

    # ------------------------------------------------------------------ events

    def log_event(self, event: Envelope) -> None:
        """Log one event (device sample batches are buffered: call ``flush`` at the end)."""
        if isinstance(event, (JoystickSampled, RobotStateSampled)):
            self._buffer_samples(event)
            return
        self.flush()
        rec = self.rec
        rec.set_time("seq", sequence=event.seq)
        rec.set_time("time", timestamp=event.time_ns * 1e-9)
        kind = event.kind  # type: ignore[attr-defined]
        rec.log("events", rr.TextLog(f"[{event.seq}] {kind}{self._describe(event)}", level=rr.TextLogLevel.INFO))
        if isinstance(event, SessionStarted):
            self.task = task_from_dict(event.task)
            self.method = event.learner.method
            self._log_task(self.task)
        elif isinstance(event, DemonstrationRecorded):
            xy = np.asarray(event.samples)[:, 1:3]
            colour = SOURCE_COLOURS.get(event.source, (120, 120, 120))
            rec.log(f"demos/{event.demo_id}", rr.LineStrips2D([xy], colors=[colour], radii=0.0025, labels=[f"demo {event.demo_id}"]))
        elif isinstance(event, DemonstrationDiscarded):
            rec.log(f"demos/{event.demo_id}", rr.Clear(recursive=True))
        elif isinstance(event, ModelFitted):
            self.models[event.seq] = event
            self._log_components(event)
        elif isinstance(event, PolicyEvaluated):
            self._log_evaluation(event)
        elif isinstance(event, EntropyMapComputed):
            self._log_entropy(event)
        elif isinstance(event, GuidanceSuggested):
            rec.log(
                "guidance/suggestion",
                rr.Points2D([event.point[:2]], radii=0.014, colors=[(255, 200, 0)], labels=[f"next: {event.suggested_index}"]),
            )
        elif isinstance(event, (PhaseChanged, SessionEnded)):
            rec.log("guidance/suggestion", rr.Clear(recursive=False))

    @staticmethod
    def _describe(event: Envelope) -> str:
        if isinstance(event, DemonstrationRecorded):
            return f": demo {event.demo_id} ({event.source}) from grid point {event.grid_index}, {len(event.samples)} samples"
        if isinstance(event, ModelFitted):
            return f": K={event.n_components} on demos {list(event.demo_ids)}"
        if isinstance(event, PolicyEvaluated):
            return f": efficacy {event.efficacy:.3f} ({sum(event.success)}/{len(event.success)})"
        if isinstance(event, GuidanceSuggested):
            return f": {event.rule} -> point {event.suggested_index} ({event.display})"
        if isinstance(event, (PhaseChanged,)):
            return f": {event.phase}"
        if isinstance(event, SessionEnded):
            return f": {event.reason}"
        if isinstance(event, DemonstrationDiscarded):
            return f": demo {event.demo_id} ({event.reason})"
        return ""

    def _log_components(self, event: ModelFitted) -> None:
        task = self.task
        if task is None:
            return
        model = tpgmm(event)
        A, b = situation_frames(task)
        mid = int(np.argmin(np.linalg.norm(task.grid_points() - task.grid_points().mean(0), axis=1)))
        # Each component seen in the global frame of the middle situation: the product of
        # its frames' Gaussians (spatial part).
        centres, axes, angles = [], [], []
        for k in range(model.n_components):
            mus = [A[mid, j] @ model.means_[k, j, 1:] + b[mid, j] for j in range(A.shape[1])]
            covs = [A[mid, j] @ model.covariances_[k, j, 1:, 1:] @ A[mid, j].T for j in range(A.shape[1])]
            m, s = product_of_gaussians(np.array(mus), np.array(covs))
            w, v = np.linalg.eigh(s[:2, :2])
            centres.append(m[:2])
            axes.append(2.0 * np.sqrt(np.maximum(w, 0.0)))  # 2 standard deviations
            angles.append(np.arctan2(v[1, 1], v[0, 1]))
        curves = []
        t = np.linspace(0, 2 * np.pi, 49)
        for c, (a0, a1), ang in zip(centres, axes, angles):
            local = np.column_stack([a0 * np.cos(t), a1 * np.sin(t)])
            rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
            # eigenvector 1 (largest) is along `ang`; map local x to the minor, y to the major axis.
            curves.append(local @ rot.T + c)
        self.rec.log("model/components", rr.LineStrips2D(curves, colors=[(150, 60, 160)], radii=0.0015))

    def _log_evaluation(self, event: PolicyEvaluated) -> None:
        task = self.task
        if task is None:
            return
        pts = task.grid_points()[:, :2]
        colours = np.where(np.array(event.success)[:, None], BLUE, RED)
        self.rec.log("grid/outcome", rr.Points2D(pts, colors=colours, radii=0.006))
        self.rec.log("metrics/efficacy", rr.Scalars(event.efficacy))
        self.rec.log("metrics/efficiency", rr.Scalars(event.efficiency))
        self.rec.log("metrics/n_demos", rr.Scalars(event.n_demos))
        model = self.models.get(event.model_seq)
        if model is not None and self.show_reproductions:
            A, b = situation_frames(task)
            mean, _ = tpgmm(model).reproduce_batch(task.time_base(), A, b, method=self.method)  # type: ignore[arg-type]
            if trajectories_digest(mean) != event.trajectories_sha256:
                self.warnings.append(f"seq {event.seq}: recomputed reproductions differ from the recorded digest")
            self.rec.log("grid/reproductions", rr.LineStrips2D(list(mean[..., :2]), colors=colours, radii=0.0008))

    def _log_entropy(self, event: EntropyMapComputed) -> None:
        task = self.task
        if task is None:
            return
        ent = np.array(event.entropy)
        top = float(ent.max()) if ent.size and ent.max() > 0 else 1.0
        dx, dy = task.grid.spacing
        self.rec.log(
            "guidance/entropy",
            rr.Boxes2D(
                centers=task.grid_points()[:, :2],
                half_sizes=[[0.45 * dx, 0.45 * dy]] * len(ent),
                colors=heat_colours(ent / top),
                labels=None,
            ),
        )
        self.rec.log("metrics/max_entropy", rr.Scalars(float(ent.max()) if ent.size else 0.0))

    def _buffer_samples(self, event: JoystickSampled | RobotStateSampled) -> None:
        if isinstance(event, JoystickSampled):
            entity, values = "devices/joystick/axes", np.asarray(event.axes, float)
        else:
            entity, values = "devices/robot/position", np.asarray(event.position, float)
        times, rows = self._samples.setdefault(entity, ([], []))
        times.append(np.asarray(event.t_ns, dtype=np.int64))
        rows.append(values)
        self._n_buffered += len(event.t_ns)
        if self._n_buffered >= self.sample_block:
            self.flush()

    def flush(self) -> None:
        """Send the buffered device samples."""
        for entity, (times, rows) in self._samples.items():
            t = np.concatenate(times)
            self.rec.send_columns(
                entity,
                indexes=[rr.TimeColumn("time", timestamp=t * 1e-9)],
                columns=rr.Scalars.columns(scalars=np.concatenate(rows)),
            )
        self._samples = {}
        self._n_buffered = 0


def recording_for(session_id: str) -> rr.RecordingStream:
    """One recording per session, ``recording_id`` = session id."""
    return rr.RecordingStream(APP_ID, recording_id=session_id)


def log_session(events: Iterable[Envelope], recording: rr.RecordingStream | None = None, show_reproductions: bool = True) -> tuple[rr.RecordingStream, SessionLogger]:
    """Log a whole event stream; the recording is made from the first (header) event."""
    logger: SessionLogger | None = None
    for event in events:
        if logger is None:
            rec = recording or recording_for(event.session_id)
            logger = SessionLogger(rec, show_reproductions)
        logger.log_event(event)
    if logger is None:
        raise ValueError("the session holds no events")
    logger.flush()
    return logger.rec, logger


def save_rrd(events: Iterable[Envelope], path: str | Path, show_reproductions: bool = True) -> SessionLogger:
    """Write a session's events as a .rrd file (with the default blueprint)."""
    events = iter(events)
    first = next(events, None)
    if first is None:
        raise ValueError("the session holds no events")
    rec = recording_for(first.session_id)
    rec.save(str(path), default_blueprint=default_blueprint())

    def chained():
        yield first
        yield from events

    _, logger = log_session(chained(), rec, show_reproductions)
    rec.flush()
    rec.disconnect()
    return logger
