"""The Rerun visualiser of sessions (the only module that imports rerun).

``SessionLogger`` turns session events, from a file or a live stream, into a Rerun
recording (one per session, ``recording_id`` = session id). Everything lies in the
plane z = 0 of a 3-D view seen from above with y up, as in the paper (Rerun's 2-D views
are y-down); overlays sit a little above the plane so they draw over it:

* ``maze/*`` (static): workspace outline, walls (filled, a mid grey that shows on the
  dark and the light theme), start zone, test grid, goal;
* ``demos/<id>``: each demonstration as a line strip coloured by source, its label at
  its start point (``demos/<id>/start``); cleared when the demo is discarded;
* ``grid/outcome``: success (blue) or failure (red) per grid point, as on the headset;
  ``grid/reproductions``: the model's reproduced trajectory from every grid point
  (recomputed from the stored model and checked against the recorded evaluation:
  ``reproductions_agree``);
* ``guidance/entropy``: the entropy heatmap as filled cells on the absolute scale of
  the formula (0 .. ``learner.entropy.FORMULA_MAX``), its legend ``guidance/legend``;
  ``guidance/suggestion``: the suggested next point, ringed black and white so it
  shows on any colour, its "next: N" label above the grid (clear of the demo labels)
  joined to the ring by a line, all cleared where ``fold`` clears it (the demo that
  follows it, a new fit, a phase change, the end); ``model/components``: the GMM components as
  2-sigma ellipses in the global frame of the middle test situation (the view says so), or
  for a ProMP session its conditioned path there, a 2-sigma ellipse at each basis centre;
* ``metrics/demos/n_demos``, ``metrics/components/K`` (a ProMP's ``metrics/components/basis``; each on its own plot),
  ``metrics/rates/*`` (efficacy, efficiency, 0..1),
  ``metrics/entropy/*`` (max and mean, nats); ``events``: a text log of every event but
  the device sample batches; ``devices/*``: joystick and robot samples (sent in column
  blocks with ``send_columns``; no devices plot for a simulated session, which has none).

A 3-D task (the shelf, ``learner.shelf``) is drawn where it is, z up, seen from the
teacher's side (``lfdlog.scene3d``): the same entities, with the obstacles (boards and
walls) as solid boxes, the workspace and the test grid's zone as wireframe boxes,
demos and reproductions as 3-D paths, the outcome per grid point as a sphere, its
entropy as a wireframe cube around it, the suggestion ringed in the plane of the
shelf's front, and the GMM components as 2-sigma ellipsoids.

Timelines: ``seq`` (the event sequence, the default: scrubbing to a seq shows what
``fold`` gives at that seq) and ``time`` (wall clock).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from learner.settings import LearnerSettings
from learner.task import Ball, Box, TaskSpec

from . import scene3d
from .drawing import (
    BLUE,
    OUTLINE,
    RED,
    SOURCE_COLOURS,
    WALL,
    WALL_HEIGHT,
    Z,
    circle,
    component_gaussians,
    ellipse_outline,
    entropy_top,
    heat_colours,
    label_place,
    lift,
    outline,
    rect,
)
from .codec import trajectories_digest
from .errors import InvalidInputError, OutputError
from .mapping import header_task
from .reproductions import reproduce, reproductions_agree
from .events import (
    DemonstrationDiscarded,
    DemonstrationRecorded,
    EntropyMapComputed,
    Envelope,
    GuidanceSuggested,
    HeadsetCalibrated,
    HeadsetDrew,
    JoystickSampled,
    ModelFitted,
    PrimitiveFitted,
    PhaseChanged,
    PolicyEvaluated,
    RobotStateSampled,
    SessionEnded,
    SessionStarted,
)

APP_ID = "lfdlog"
# ---------------------------------------------------------------------- layout


def _model_words(family: str, dim: int) -> str:
    """What the scene's model entity shows, for the view's title."""
    shape = "ellipsoids" if dim == 3 else "ellipses"
    if family == "promp":
        return f"ProMP path: 2-sigma {shape} at its basis centres, in the middle test point"
    return f"GMM {shape}: 2 sigma, in the frame of the middle test point"


def default_blueprint(task: TaskSpec | None = None, devices: bool = True, family: str = "tpgmm") -> rrb.Blueprint:
    """The layout: the plane seen from above (y up; a 3-D task from the teacher's side,
    z up), demos, the model's size (K, or a ProMP's basis count), rates, entropy, devices
    (unless ``devices`` is False: a simulated session samples none) and the event log;
    ``seq`` as the timeline. ``family``: the session's learner (the titles say what is drawn)."""
    if task is not None and task.dim == 3:
        return _blueprint(_scene_3d(task, family), devices, family)
    if task is not None:
        lo, hi = np.asarray(task.workspace.lower[:2], float), np.asarray(task.workspace.upper[:2], float)
    else:
        lo, hi = np.zeros(2), np.ones(2)
    centre, extent = 0.5 * (lo + hi), float(np.max(hi - lo))
    eye = rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital, position=(centre[0], centre[1], 1.25 * extent), look_target=(centre[0], centre[1], 0.0), eye_up=(0.0, 1.0, 0.0)
    )
    plane = rrb.Spatial3DView(
        name=f"maze (from above, y up; {_model_words(family, 2)})", origin="/", contents=SCENE,
        eye_controls=eye, line_grid=rrb.LineGrid3D(visible=False),
    )
    return _blueprint(plane, devices, family)


SCENE = ["/maze/**", "/demos/**", "/grid/**", "/guidance/**", "/model/**"]


def _scene_3d(task: TaskSpec, family: str = "tpgmm") -> rrb.Spatial3DView:
    """A 3-D task seen from the teacher's side (-y), a little from above, z up."""
    lo, hi = np.asarray(task.workspace.lower, float), np.asarray(task.workspace.upper, float)
    centre, extent = 0.5 * (lo + hi), float(np.max(hi - lo))
    eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=(centre[0], lo[1] - 1.6 * extent, hi[2] + 0.6 * extent),
                            look_target=tuple(centre), eye_up=(0.0, 0.0, 1.0))
    return rrb.Spatial3DView(
        name=f"{task.name} (3-D, z up, seen from the teacher's side; {_model_words(family, 3)})",
        origin="/", contents=SCENE, eye_controls=eye, line_grid=rrb.LineGrid3D(visible=False),
    )


def _blueprint(plane: rrb.Spatial3DView, devices: bool, family: str = "tpgmm") -> rrb.Blueprint:
    size = "ProMP basis functions (BIC)" if family == "promp" else "GMM components (K)"
    return rrb.Blueprint(
        rrb.Horizontal(
            plane,
            rrb.Vertical(
                rrb.TimeSeriesView(name="demonstrations (n_demos)", origin="/metrics/demos"),
                rrb.TimeSeriesView(name=size, origin="/metrics/components"),
                rrb.TimeSeriesView(name="rates (efficacy, efficiency)", origin="/metrics/rates", axis_y=rrb.ScalarAxis(range=(0.0, 1.0))),
                rrb.TimeSeriesView(name="entropy (nats)", origin="/metrics/entropy"),
                *([rrb.TimeSeriesView(name="devices", origin="/devices")] if devices else []),
                rrb.TextLogView(name="events", origin="/events"),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="seq", state="expanded"),
    )


class SessionLogger:
    """Logs one session's events into ``recording`` (make it with ``recording_for``);
    with ``send_blueprint`` the layout fitted to the task is sent at ``SessionStarted``
    (a live stream, where the task is not known when the recording is opened)."""

    def __init__(self, recording: rr.RecordingStream, show_reproductions: bool = True, sample_block: int = 20_000, send_blueprint: bool = False) -> None:
        self.rec = recording
        self.task: TaskSpec | None = None
        self.learner = LearnerSettings()  # the session's learner (family, how it reproduces), from its header
        self.formula = "paper"
        self.show_reproductions = show_reproductions
        self.send_blueprint = send_blueprint
        self.models: dict[int, ModelFitted | PrimitiveFitted] = {}
        self.warnings: list[str] = []
        # Device samples are sent in blocks of columns (one send_columns call per block):
        # a row-by-row log call costs ~40 us, a sample here ~0.1 us.
        self.sample_block = sample_block
        self._samples: dict[str, tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]] = {}
        self._n_buffered = 0

    # ------------------------------------------------------------------ static

    def _at(self, points: np.ndarray, layer: str) -> np.ndarray:
        """Task points (..., D) in the view: a plane task's on the plane at ``layer``'s
        height, a 3-D task's where they are."""
        p = np.asarray(points, float)
        return p[..., :3] if self.task is not None and self.task.dim == 3 else lift(p, Z[layer])

    def _log_task(self, task: TaskSpec, devices: bool = True) -> None:
        if task.dim == 3:
            self._log_task_3d(task)
            self._log_legend(task)
            if self.send_blueprint:
                self.rec.send_blueprint(default_blueprint(task, devices, self.learner.family), make_active=True, make_default=True)
            return
        rec = self.rec
        ws = task.workspace
        rec.log("maze/workspace", rr.LineStrips3D([lift(rect(ws.lower, ws.upper), 0.0)], colors=[OUTLINE], radii=0.0015), static=True)
        if task.obstacles:
            walls = [outline(ob) for ob in task.obstacles]
            rec.log("maze/walls", rr.LineStrips3D([lift(w, WALL_HEIGHT) for w in walls], colors=[WALL], radii=0.002), static=True)
            boxes = [ob for ob in task.obstacles if isinstance(ob, Box)]
            if boxes:
                rec.log(
                    "maze/walls/fill",
                    rr.Boxes3D(
                        centers=[(b.center[0], b.center[1], 0.5 * WALL_HEIGHT) for b in boxes],
                        half_sizes=[(0.5 * b.size[0], 0.5 * b.size[1], 0.5 * WALL_HEIGHT) for b in boxes],
                        rotation_axis_angles=[rr.RotationAxisAngle(axis=(0, 0, 1), radians=b.yaw) for b in boxes],
                        colors=[WALL], fill_mode="solid",
                    ),
                    static=True,
                )
        g = task.grid
        rec.log(f"maze/{task.grid_varies}_zone", rr.LineStrips3D([lift(rect(g.lower, g.upper), 0.0)], colors=[(120, 120, 220)], radii=0.001), static=True)
        pts = task.grid_points()[:, :2]
        rec.log("maze/grid", rr.Points3D(lift(pts, 0.0), radii=0.002, colors=[(150, 150, 150)]), static=True)
        fixed = (task.goal if task.grid_varies == "start" else task.start).points()[:, :2]
        name = "goal" if task.grid_varies == "start" else "start"
        rec.log(f"maze/{name}", rr.Points3D(lift(fixed, Z["outcome"]), radii=0.01, colors=[(20, 160, 60)], labels=[name]), static=True)
        self._log_legend(task)
        if self.send_blueprint:
            rec.send_blueprint(default_blueprint(task, devices, self.learner.family), make_active=True, make_default=True)

    def _log_task_3d(self, task: TaskSpec) -> None:
        """A 3-D task's static scene: obstacles solid, workspace and grid zone as wireframes."""
        rec, ws, g = self.rec, task.workspace, task.grid

        def frame(lower, upper) -> rr.Boxes3D:
            lo, hi = np.asarray(lower, float), np.asarray(upper, float)
            return rr.Boxes3D(centers=[0.5 * (lo + hi)], half_sizes=[np.maximum(0.5 * (hi - lo), 1e-4)], colors=[OUTLINE], fill_mode="majorwireframe", radii=0.0015)

        rec.log("maze/workspace", frame(ws.lower, ws.upper), static=True)
        boxes = [ob for ob in task.obstacles if isinstance(ob, Box)]
        balls = [ob for ob in task.obstacles if isinstance(ob, Ball)]
        if boxes:
            rec.log("maze/walls", rr.Boxes3D(centers=[b.center for b in boxes], half_sizes=[scene3d.box_half_sizes(b.size) for b in boxes],
                                             colors=[WALL], fill_mode="solid"), static=True)
        if balls:
            rec.log("maze/walls/balls", rr.Ellipsoids3D(centers=[b.center for b in balls], half_sizes=[(b.radius,) * 3 for b in balls],
                                                        colors=[WALL], fill_mode="solid"), static=True)
        rec.log(f"maze/{task.grid_varies}_zone", frame(g.lower, g.upper), static=True)
        rec.log("maze/grid", rr.Points3D(task.grid_points(), radii=0.003, colors=[(150, 150, 150)]), static=True)
        fixed = (task.goal if task.grid_varies == "start" else task.start).points()
        name = "goal" if task.grid_varies == "start" else "start"
        rec.log(f"maze/{name}", rr.Points3D(fixed, radii=0.012, colors=[(20, 160, 60)], labels=[name]), static=True)

    def _log_legend(self, task: TaskSpec) -> None:
        """The heatmap's colour scale as a row of cells under the grid (a 3-D task's:
        on the floor in front of it), 0 to the top."""
        g, ws = task.grid, task.workspace
        n, top = 10, entropy_top(self.formula)
        if task.dim == 3:
            centres, half, ends = scene3d.legend_row(g.lower, g.upper, ws.lower[1] + 0.02, n)
            self.rec.log("guidance/legend", rr.Boxes3D(centers=centres, half_sizes=[half] * n, colors=heat_colours(np.linspace(0, 1, n)),
                                                       fill_mode="solid"), static=True)
            self.rec.log("guidance/legend/labels", rr.Points3D(ends, radii=0.0005, colors=[WALL], labels=["0", f"{top:.3f} nats ({self.formula})"],
                                                               show_labels=True), static=True)
            return
        width = g.upper[0] - g.lower[0]
        y = max(ws.lower[1], g.lower[1]) - 0.03
        xs = g.lower[0] + (np.arange(n) + 0.5) * width / n
        self.rec.log(
            "guidance/legend",
            rr.Boxes3D(centers=lift(np.column_stack([xs, np.full(n, y)]), Z["heat"]), half_sizes=[(0.5 * width / n, 0.006, 0.0001)] * n,
                       colors=heat_colours(np.linspace(0, 1, n)), fill_mode="solid"),
            static=True,
        )
        # The end labels on points of their own, in the walls' mid grey (readable on the
        # dark and the light theme; a label takes its entity's colour).
        ends = np.array([[g.lower[0], y - 0.012], [g.upper[0], y - 0.012]])
        self.rec.log(
            "guidance/legend/labels",
            rr.Points3D(lift(ends, Z["heat"]), radii=0.0005, colors=[WALL], labels=["0", f"{top:.3f} nats ({self.formula})"], show_labels=True),
            static=True,
        )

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
            self.task = header_task(event)
            self.learner = event.learner
            self.formula = event.guidance.formula
            self._log_task(self.task, devices=event.demo_source is None)
        elif isinstance(event, DemonstrationRecorded):
            xy = self._at(np.asarray(event.samples)[:, 1:], "demos")
            colour = SOURCE_COLOURS.get(event.source, (120, 120, 120))
            rec.log(f"demos/{event.demo_id}", rr.LineStrips3D([xy], colors=[colour], radii=0.0025))
            rec.log(f"demos/{event.demo_id}/start", rr.Points3D(xy[:1], colors=[colour], radii=0.004, labels=[f"demo {event.demo_id}"], show_labels=True))
            # The demonstration answers the suggestion (replay's fold says "no suggestion" from here).
            rec.log("guidance/suggestion", rr.Clear(recursive=True))
        elif isinstance(event, DemonstrationDiscarded):
            rec.log(f"demos/{event.demo_id}", rr.Clear(recursive=True))
        elif isinstance(event, (ModelFitted, PrimitiveFitted)):
            self.models[event.seq] = event
            self._log_components(event)
            if isinstance(event, ModelFitted):
                rec.log("metrics/components/K", rr.Scalars(event.n_components))
            else:
                rec.log("metrics/components/basis", rr.Scalars(event.n_basis))
            # A new fit supersedes the suggestion (replay's fold says "no suggestion" from here).
            rec.log("guidance/suggestion", rr.Clear(recursive=True))
        elif isinstance(event, PolicyEvaluated):
            self._log_evaluation(event)
        elif isinstance(event, EntropyMapComputed):
            self._log_entropy(event)
        elif isinstance(event, GuidanceSuggested):
            p = np.asarray(event.point, float)
            r = 0.6 * max(self.task.grid.spacing) if self.task is not None else 0.02
            if self.task is None or self.task.dim == 2:
                q = p[:2]
                rec.log("guidance/suggestion", rr.Points3D(lift(q[None], Z["suggestion"]), radii=0.005, colors=[(255, 255, 255)]))
                rec.log("guidance/suggestion/ring", rr.LineStrips3D([lift(circle(q, r), Z["suggestion"])] * 2, colors=[(0, 0, 0), (255, 255, 255)], radii=[0.003, 0.0012]))
                # The "next: N" label above the grid, joined to its ring by a line: at the point
                # itself it lay on the demo labels (each demo starts at a grid point).
                at = label_place(q, self.task.grid if self.task is not None else None, r)
                rec.log("guidance/suggestion/label", rr.Points3D(lift(at[None], Z["suggestion"]), radii=0.0005, colors=[WALL],
                                                                 labels=[f"next: {event.suggested_index}"], show_labels=True))
                rec.log("guidance/suggestion/leader", rr.LineStrips3D([lift(np.array([q + (0.0, r), at]), Z["suggestion"])], colors=[WALL], radii=0.0008))
            else:  # in 3-D: a ring facing the teacher, the label at the point
                ring = scene3d.ring_facing_teacher(p, 0.4 * min(self.task.grid.steps))
                rec.log("guidance/suggestion", rr.Points3D(self._at(p[None], "suggestion"), radii=0.005, colors=[(255, 255, 255)], labels=[f"next: {event.suggested_index}"], show_labels=True))
                rec.log("guidance/suggestion/ring", rr.LineStrips3D([ring] * 2, colors=[(0, 0, 0), (255, 255, 255)], radii=[0.003, 0.0012]))
        elif isinstance(event, (PhaseChanged, SessionEnded)):
            rec.log("guidance/suggestion", rr.Clear(recursive=True))

    @staticmethod
    def _describe(event: Envelope) -> str:
        if isinstance(event, DemonstrationRecorded):
            return f": demo {event.demo_id} ({event.source}) from grid point {event.grid_index}, {len(event.samples)} samples"
        if isinstance(event, ModelFitted):
            return f": K={event.n_components} on demos {list(event.demo_ids)}"
        if isinstance(event, PrimitiveFitted):
            return f": ProMP, {event.n_basis} basis functions on demos {list(event.demo_ids)}"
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
        # Headset reports: text only (the pose is in the headset's WebXR space, not the task's plane).
        if isinstance(event, HeadsetCalibrated):
            return f": {event.method} in {event.reference_space!r} at {tuple(round(x, 3) for x in event.position)} m"
        if isinstance(event, HeadsetDrew):
            return f": {event.display} of evaluation {event.evaluation_seq} (after seq {event.drawn_seq})"
        return ""

    def _log_components(self, event: ModelFitted | PrimitiveFitted) -> None:
        """A TP-GMM's components, or a ProMP's step Gaussians along its path, in the
        middle test situation (``drawing.component_gaussians``)."""
        if self.task is None:
            return
        if self.task.dim == 3:
            gaussians = component_gaussians(event, self.task)
            axes = [scene3d.ellipsoid(c) for _, c in gaussians]
            self.rec.log("model/components", rr.Ellipsoids3D(centers=[m for m, _ in gaussians], half_sizes=[h for h, _ in axes],
                                                             quaternions=[rr.Quaternion(xyzw=q) for _, q in axes],
                                                             colors=[(200, 90, 210)], fill_mode="majorwireframe", line_radii=0.001))
            return
        curves = [lift(ellipse_outline(m[:2], c[:2, :2]), Z["model"]) for m, c in component_gaussians(event, self.task)]
        self.rec.log("model/components", rr.LineStrips3D(curves, colors=[(200, 90, 210)], radii=0.0015))

    def _log_evaluation(self, event: PolicyEvaluated) -> None:
        task = self.task
        if task is None:
            return
        colours = np.where(np.array(event.success)[:, None], BLUE, RED)
        self.rec.log("grid/outcome", rr.Points3D(self._at(task.grid_points(), "outcome"), colors=colours, radii=0.006 if task.dim == 2 else 0.012))
        self.rec.log("metrics/rates/efficacy", rr.Scalars(event.efficacy))
        self.rec.log("metrics/rates/efficiency", rr.Scalars(event.efficiency))
        self.rec.log("metrics/demos/n_demos", rr.Scalars(event.n_demos))
        model = self.models.get(event.model_seq)
        if model is not None and self.show_reproductions:
            mean = reproduce(task, self.learner, model)
            if trajectories_digest(mean) != event.trajectories_sha256 and not reproductions_agree(task, mean, event):
                self.warnings.append(f"seq {event.seq}: recomputed reproductions differ from the recorded ones "
                                     "(distances to the goal beyond the audit's tolerance, or other counts outside the workspace)")
            self.rec.log("grid/reproductions", rr.LineStrips3D(list(self._at(mean, "reproductions")), colors=colours, radii=0.0008))

    def _log_entropy(self, event: EntropyMapComputed) -> None:
        task = self.task
        if task is None:
            return
        ent = np.array(event.entropy)
        top = entropy_top(event.formula)  # absolute: the same colour means the same entropy all session
        dx, dy = task.grid.spacing
        if task.dim == 3:  # a wireframe cube around each grid point's outcome sphere
            half = 0.3 * min(task.grid.steps)
            cells = rr.Boxes3D(centers=task.grid_points(), half_sizes=[[half] * 3] * len(ent), colors=heat_colours(ent / top),
                               fill_mode="majorwireframe", radii=0.002)
        else:
            cells = rr.Boxes3D(centers=lift(task.grid_points()[:, :2], Z["heat"]), half_sizes=[[0.5 * dx, 0.5 * dy, 0.0001]] * len(ent),
                               colors=heat_colours(ent / top), fill_mode="solid")
        self.rec.log("guidance/entropy", cells)
        self.rec.log("metrics/entropy/max", rr.Scalars(float(ent.max()) if ent.size else 0.0))
        self.rec.log("metrics/entropy/mean", rr.Scalars(float(ent.mean()) if ent.size else 0.0))

    def _buffer_samples(self, event: JoystickSampled | RobotStateSampled) -> None:
        if isinstance(event, JoystickSampled):
            entity, values = "devices/joystick/axes", np.asarray(event.axes, float)
        else:
            entity, values = "devices/robot/position", np.asarray(event.position, float)
        times, seqs, rows = self._samples.setdefault(entity, ([], [], []))
        times.append(np.asarray(event.t_ns, dtype=np.int64))
        seqs.append(np.full(len(event.t_ns), event.seq, dtype=np.int64))  # on the seq timeline too (the default)
        rows.append(values)
        self._n_buffered += len(event.t_ns)
        if self._n_buffered >= self.sample_block:
            self.flush()

    def flush(self) -> None:
        """Send the buffered device samples."""
        for entity, (times, seqs, rows) in self._samples.items():
            t = np.concatenate(times)
            self.rec.send_columns(
                entity,
                indexes=[rr.TimeColumn("time", timestamp=t * 1e-9), rr.TimeColumn("seq", sequence=np.concatenate(seqs))],
                columns=rr.Scalars.columns(scalars=np.concatenate(rows)),
            )
        self._samples = {}
        self._n_buffered = 0


def telemetry_off_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for every Rerun process lfdlog starts (native viewer, web viewer
    server): Rerun reads its analytics setting from ``$XDG_CONFIG_HOME/rerun/analytics.json``
    (its ``rerun analytics disable``), so lfdlog points it at a config folder of its own
    where analytics are disabled, not touching the user's. The web viewer's page keeps its
    own setting in the browser (see docs/issue notes): this covers the processes only."""
    import os
    import subprocess
    import sys

    env = dict(os.environ if base is None else base)
    home = Path(env.get("XDG_CACHE_HOME") or Path("~/.cache").expanduser()) / "lfdlog" / "rerun-config"
    env["XDG_CONFIG_HOME"] = str(home)
    env["RERUN_TELEMETRY_ENABLED"] = "false"  # Rerun's own performance telemetry (OpenTelemetry) off too
    if not (home / "rerun" / "analytics.json").exists():
        home.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "rerun", "analytics", "disable"], env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return env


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


DRAIN_EVERY = 2000  # events between writes of the encoded stream to the .rrd file


class RrdFile:
    """An .rrd file that lfdlog writes itself from the recording's encoded stream (a
    ``BinaryStream`` sink, beside any ``grpc`` viewers' sinks): a full disk is an
    ``OutputError`` said naming ``name`` (the file ``path`` becomes), where Rerun's own
    file writer dies and leaves its flush waiting for ever. ``path`` must be new."""

    def __init__(self, rec: rr.RecordingStream, path: str | Path, name: str | Path | None = None, grpc: Sequence[str] = ()) -> None:
        self.rec, self.name = rec, name or path
        self.stream = rec.binary_stream()
        if grpc:  # a tee: the stream and each viewer get every message from here on
            rec.set_sinks(self.stream, *(rr.GrpcSink(url) for url in grpc))
        try:
            self._fh = open(path, "xb")
        except OSError as exc:
            raise self._said(exc) from None

    def _said(self, exc: OSError) -> OutputError:
        return OutputError(f"could not write {self.name}: {exc.strerror or exc}; nothing was kept: free some space "
                           "(or choose another folder) and run it again")

    def drain(self, flush: bool = False) -> None:
        """Write the bytes encoded so far (bounded memory on a long session)."""
        try:
            data = self.stream.read(flush=flush)
            if data:
                self._fh.write(data)
        except OSError as exc:
            self._fh.close()
            raise self._said(exc) from None

    def close(self) -> None:
        """Everything logged so far on the disk, the file closed."""
        self.rec.flush()
        self.drain(True)
        try:
            with self._fh:
                self._fh.flush()
                os.fsync(self._fh.fileno())
        except OSError as exc:
            raise self._said(exc) from None

    def abandon(self) -> None:
        """Close the file after a failure (its temporary name is removed by the caller)."""
        self._fh.close()


SPAWN_PORT = 9876  # where a spawned native viewer takes data (Rerun's default)


def connect_viewers(rec: rr.RecordingStream, grpc: Sequence[str]) -> None:
    """Send the recording to each viewer address (none: nowhere)."""
    if len(grpc) == 1:
        rec.connect_grpc(grpc[0])
    elif grpc:
        rec.set_sinks(*(rr.GrpcSink(url) for url in grpc))


def save_rrd(events: Iterable[Envelope], path: str | Path, show_reproductions: bool = True, name: str | Path | None = None) -> SessionLogger:
    """Write a session's events as a .rrd file (with the default blueprint); ``name`` is
    the file it becomes (``path`` being its temporary name), said if it cannot be written."""
    events = iter(events)
    first = next(events, None)
    if first is None:
        raise InvalidInputError("the session holds no events")
    rec = recording_for(first.session_id)
    task = header_task(first) if isinstance(first, SessionStarted) else None
    devices = not (isinstance(first, SessionStarted) and first.demo_source is not None)
    family = first.learner.family if isinstance(first, SessionStarted) else "tpgmm"
    out: RrdFile | None = None
    try:
        out = RrdFile(rec, path, name)
        # Active too: the web viewer showed its own heuristic layout for a served file with a default blueprint only.
        rec.send_blueprint(default_blueprint(task, devices, family), make_active=True, make_default=True)

        def chained() -> Iterator[Envelope]:
            yield first
            for n, event in enumerate(events, 1):
                if n % DRAIN_EVERY == 0:  # bounded memory: the encoded bytes so far go to the file
                    out.drain()
                yield event

        _, logger = log_session(chained(), rec, show_reproductions)
        out.close()
    finally:
        if out is not None:
            out.abandon()  # closed already when whole
        rec.disconnect()
    return logger
