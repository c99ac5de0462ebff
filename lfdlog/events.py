"""The session's immutable events: frozen pydantic models, past-tense names.

Every event carries the envelope (``seq`` gap-free from 0, ``session_id``, ``time_ns``,
``kind``, ``schema_version``, ``prev_hash``, ``hash``) and its kind's payload. Events are
facts: a botched demonstration is withdrawn by a ``DemonstrationDiscarded`` event, never
deleted. ``Event`` is the discriminated union of all kinds on ``kind``.

This module knows neither files nor wires: ``lfdlog.codec`` turns events into bytes.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, Union, get_args

from pydantic import BaseModel, ConfigDict, Field

from learner.settings import GuidanceSettings, LearnerSettings

GENESIS_HASH = "0" * 64
PHASES = ("baseline", "training", "retention", "transfer")
DEMO_SOURCES = ("human", "planner", "expert", "simulated")

Vector = tuple[float, ...]


class Envelope(BaseModel):
    """Fields every event carries. ``hash`` is the sha256 of the event's canonical
    encoding without ``hash`` (see ``lfdlog.codec``); ``prev_hash`` is the previous
    event's hash (``GENESIS_HASH`` for seq 0), so the chain shows any edit or removal."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    SCHEMA_VERSION: ClassVar[int] = 1

    kind: str = ""  # each event class narrows it to its own name (the union's discriminator)
    seq: int = Field(default=0, ge=0)
    session_id: str = ""
    time_ns: int = Field(default=0, ge=0)
    schema_version: int = 1
    prev_hash: str = GENESIS_HASH
    hash: str = ""


class DerivedFrom(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    file_sha256: str
    session_id: str


class RobotDescription(BaseModel):
    """The arm a live session drove (issue 23; ``bridges.robots``): its model, the sha256
    of the URDF it was simulated with, its joints in the order of ``JointStateSampled``
    with their limits (rad, rad/s), and where the task's plane sat in its base frame (m:
    the task's (0, 0), its unit x and y axes, the tool's fixed z and x axes)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: Literal["iiwa14"]
    model: str
    urdf_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    joints: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    plane_origin: tuple[float, float, float]
    plane_x: tuple[float, float, float]
    plane_y: tuple[float, float, float]
    tool_z: tuple[float, float, float]
    tool_x: tuple[float, float, float]


class ImportedFrom(BaseModel):
    """Where an imported session's demonstrations came from (``lfdlog import rosbag2``):
    the bag folder's name, the sha256 of each of its files (``metadata.yaml`` and the
    storage files), the topics read with their message types, the pose frame, and the
    rule that cut the pose stream into demonstrations (start and stop button presses)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    format: Literal["rosbag2"] = "rosbag2"
    bag: str
    files: dict[str, str]  # file name in the bag folder -> sha256 (hex)
    topics: dict[str, str]  # role ("pose", "joy") -> topic name
    types: dict[str, str]  # role -> message type, e.g. geometry_msgs/msg/PoseStamped
    frame_id: str = ""  # the poses' header.frame_id (taken as the task's frame)
    start_button: int = Field(ge=0)
    stop_button: int = Field(ge=0)


class SessionStarted(Envelope):
    """The session header: everything needed to re-run the session.

    ``learner`` and ``guidance`` are the learner's own settings (``learner.settings``),
    every field written out. Version 2: version 1 headers had their own settings types,
    whose absent fields meant what earlier versions did; ``lfdlog.upcasts`` writes those
    meanings out, so a header reads the same whichever version wrote it. Version 3
    (2026-12-22): the learner's ``family`` and ``promp_*`` fields (absent from version 2:
    a TP-GMM), so that an older lfdlog says the file is newer instead of calling it
    invalid. (``robot`` and ``imported_from`` joined version 2 without a bump, both
    optional: None when absent.)"""

    SCHEMA_VERSION: ClassVar[int] = 3

    kind: Literal["SessionStarted"] = "SessionStarted"
    schema_version: int = 3
    tool_version: str
    task: dict[str, Any]
    learner: LearnerSettings = LearnerSettings()
    guidance: GuidanceSettings = GuidanceSettings()
    phase: str = "training"
    participant: str = ""
    condition: str = ""
    seed: int = 0
    derived_from: DerivedFrom | None = None
    notes: str = ""
    # How a simulated teacher's demos were made (demo-library settings: source, seed,
    # planner timing, expert style); None for a human teacher and for 0.1's sessions.
    demo_source: dict[str, Any] | None = None
    # The rule that canonicalises every event of this session for its hash
    # (``lfdlog.codec``); headers written before rule 2 existed lack it and mean rule 1.
    canonical_rule: int = Field(default=1, ge=1)
    # Study sessions (issue 11) record what the teacher's display showed after each
    # evaluation (``GuidanceShown``); sessions without the field recorded no such events.
    shown_events: bool = False
    # The headset host's ed25519 public key (hex) whose signed reports (HeadsetCalibrated,
    # HeadsetDrew) this session accepts; None: no headset, or a session before 0.2.
    headset_key: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    # The study this session belongs to (``lfdlog.study.manifest``: a hash of the plan and
    # the study's run); None: not a study session, or one recorded before studies named it.
    study_identity: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    # The arm the robot host drove (issue 23); None: the simulated point robot, as in
    # every session recorded before the field.
    robot: RobotDescription | None = None
    # The ROS 2 bag an imported session was made from (issue 23); None: recorded by lfdlog.
    imported_from: ImportedFrom | None = None


class PhaseChanged(Envelope):
    kind: Literal["PhaseChanged"] = "PhaseChanged"
    phase: str
    reason: str = ""


class DemonstrationRecorded(Envelope):
    """A demonstration as given: samples ``[t, x...]`` (t in s from its start, x in m)."""

    kind: Literal["DemonstrationRecorded"] = "DemonstrationRecorded"
    demo_id: int = Field(ge=0)
    source: str
    grid_index: int = Field(ge=0)
    start: Vector
    goal: Vector
    suggested_index: int | None = None
    samples: tuple[tuple[float, ...], ...]
    duration_s: float = Field(ge=0.0)


class DemonstrationRefused(Envelope):
    """A demonstration that reached the service and was refused before it was recorded
    (too many samples, too many bytes, out of its contract): the attempt is kept with its
    size, so a long demonstration is never lost without a trace (issue 22). ``n_samples``
    and ``duration_s`` when the message could be read that far, else None."""

    kind: Literal["DemonstrationRefused"] = "DemonstrationRefused"
    reason: str  # a lfdlog.wire.DropReason value (too_large, out_of_range, invalid...) or refused
    message: str = ""
    n_bytes: int = Field(ge=0)
    n_samples: int | None = None
    duration_s: float | None = None


class DemonstrationDiscarded(Envelope):
    kind: Literal["DemonstrationDiscarded"] = "DemonstrationDiscarded"
    demo_id: int = Field(ge=0)
    reason: str = ""


class ModelFitted(Envelope):
    """A TP-GMM fitted to the active demonstrations (local frames: start, goal)."""

    kind: Literal["ModelFitted"] = "ModelFitted"
    demo_ids: tuple[int, ...]
    n_components: int
    bic: dict[str, float]
    priors: tuple[float, ...]
    means: tuple[tuple[tuple[float, ...], ...], ...]  # (K, P, 1 + D)
    covariances: tuple[tuple[tuple[tuple[float, ...], ...], ...], ...]  # (K, P, 1 + D, 1 + D)
    n_iter: int
    converged: bool
    log_likelihood: float
    reg: float
    fit_s: float = 0.0  # wall time: volatile, not part of the determinism audit


class PrimitiveFitted(Envelope):
    """A ProMP fitted to the active demonstrations (``learner.promp``; issue 24), the
    second learner family's ``ModelFitted``: the weight distribution (dimension major),
    the observation noise and the basis count BIC chose. What replay, the viewer and the
    export need to reproduce it from any situation (``mapping.promp``)."""

    kind: Literal["PrimitiveFitted"] = "PrimitiveFitted"
    demo_ids: tuple[int, ...]
    n_basis: int = Field(ge=1)
    bic: dict[str, float]
    weight_mean: tuple[float, ...]  # (D n,)
    weight_cov: tuple[tuple[float, ...], ...]  # (D n, D n)
    noise_var: float
    fit_s: float = 0.0  # wall time: volatile, not part of the determinism audit


class PolicyEvaluated(Envelope):
    """The fitted model reproduced from every grid point and scored."""

    kind: Literal["PolicyEvaluated"] = "PolicyEvaluated"
    model_seq: int
    d_goal: tuple[float, ...]
    n_collision: tuple[int, ...]
    n_outside: tuple[int, ...]
    success: tuple[bool, ...]
    efficacy: float
    efficiency: float
    n_demos: int
    trajectories_sha256: str  # digest of the reproduced means (G, T, D) as float64


class EntropyMapComputed(Envelope):
    kind: Literal["EntropyMapComputed"] = "EntropyMapComputed"
    evaluation_seq: int
    weights: tuple[float, float, float]
    formula: str
    failure: tuple[float, ...]
    entropy: tuple[float, ...]


class GuidanceSuggested(Envelope):
    """The next demonstration point the guidance rule suggests (what the headset shows)."""

    kind: Literal["GuidanceSuggested"] = "GuidanceSuggested"
    entropy_seq: int
    rule: str
    display: str
    suggested_index: int
    point: Vector


class SessionEnded(Envelope):
    """How the session ended. Version 2 (2026-12-22) marks the fields that joined version
    1 after its first files without a bump (the last: ``failure``, issue 25; each optional,
    its default when absent), so a reader from before them says "newer"."""

    SCHEMA_VERSION: ClassVar[int] = 2

    kind: Literal["SessionEnded"] = "SessionEnded"
    schema_version: int = 2
    reason: str
    n_demos: int
    efficacy: float | None = None
    efficiency: float | None = None
    reached: bool = False
    missed_samples: dict[str, int] = {}  # device samples missing from their sequence numbers, per kind
    dropped_messages: int = 0  # live messages refused (never written), all reasons together
    # The refused live messages per reason (``lfdlog.wire.DropReason`` values, e.g.
    # "too_large", "not_json", "invalid", "out_of_range"); files from before have none.
    dropped_by_reason: dict[str, int] = {}
    learner_failures: int = 0  # live messages recorded whose learner step then failed
    # Jumps (or steps back) in a device's sample numbers too large for the time between
    # the two samples, per kind: counted here, not as missed samples (issue 22).
    sequence_jumps: dict[str, int] = {}
    # The headset gateway's refusals of its pages' reports, per reason (not_headset,
    # rate_limited, invalid, too_deep, superseded...), as it last reported them (issue 22).
    headset_refused_by_reason: dict[str, int] = {}
    # What failed when a live session was stopped for it (``lfdlog live``: "the robot host
    # was ended by SIGKILL"); None when nothing did. Files from before have none (issue 25).
    failure: str | None = None


class JoystickSampled(Envelope):
    """A batch of joystick samples (at most 100 ms of them): per sample its time, the
    axes in [-1, 1] and the buttons held. ``first_sample`` is the device's running
    sample number of the first one, so gaps between batches show missed samples."""

    kind: Literal["JoystickSampled"] = "JoystickSampled"
    t_ns: tuple[int, ...]
    axes: tuple[tuple[float, ...], ...]
    buttons: tuple[tuple[int, ...], ...] = ()
    first_sample: int = 0


class RobotStateSampled(Envelope):
    """A batch of robot end-effector states (m, m/s), at most 100 ms of them."""

    kind: Literal["RobotStateSampled"] = "RobotStateSampled"
    t_ns: tuple[int, ...]
    position: tuple[tuple[float, ...], ...]
    velocity: tuple[tuple[float, ...], ...] = ()
    first_sample: int = 0


class JointStateSampled(Envelope):
    """A batch of an arm's joint states (rad, rad/s), at most 100 ms of them, beside the
    end-effector states of the same samples (issue 23). ``name`` are the joints in the
    order of each sample's values, as in ``sensor_msgs/JointState``."""

    kind: Literal["JointStateSampled"] = "JointStateSampled"
    name: tuple[str, ...]
    t_ns: tuple[int, ...]
    position: tuple[tuple[float, ...], ...]
    velocity: tuple[tuple[float, ...], ...] = ()
    first_sample: int = 0


class CommandNotFollowed(Envelope):
    """A command the arm could not (fully) follow (issue 23): a joystick velocity or a
    reset to a position. ``limit``: ``joint_position``, ``joint_velocity``,
    ``singularity`` or ``out_of_reach``; ``joints`` the joints that bound it, ``value``
    and ``bound`` per joint (the position the step would reach or the velocity it asked
    for, and the limit met; rad, rad/s), or the Jacobian's smallest singular value and its
    threshold, or the shoulder-wrist distance asked for and the reach (m). ``followed``:
    the fraction of the command carried out (0: none). ``t_ns`` and ``sample``: the
    joystick sample's time and number (a reset: the robot host's clock and its last
    sample). ``position``: the end effector's task coordinates after the step. One event
    when the arm starts not following (or the limit or its joints change), not one per
    sample: the joint states show the rest."""

    kind: Literal["CommandNotFollowed"] = "CommandNotFollowed"
    t_ns: int = Field(ge=0)
    sample: int = Field(ge=0)
    command_kind: Literal["velocity", "reset"]
    command: tuple[float, ...]
    limit: Literal["joint_position", "joint_velocity", "singularity", "out_of_reach"]
    joints: tuple[str, ...] = ()
    value: tuple[float, ...] = ()
    bound: tuple[float, ...] = ()
    followed: float = Field(ge=0.0, le=1.0)
    position: tuple[float, ...] = ()


class ChainSigned(Envelope):
    """A recording host's ed25519 signature over the chain head: the event just before
    this one (``signed_seq`` = seq - 1, ``signed_hash`` = its hash = ``prev_hash``). The
    hash chain makes it cover every event up to there; ``lfdlog.signing`` says what bytes
    are signed. Written by the session writer only (after the header, after each
    teacher action and the learner's answer to it, and at the end); ``time_ns`` is the
    head's."""

    kind: Literal["ChainSigned"] = "ChainSigned"
    signed_seq: int = Field(ge=0)
    signed_hash: str
    algorithm: str = "ed25519"
    public_key: str  # 64 hex digits: the raw ed25519 public key
    signature: str  # 128 hex digits


# --- study events (issue 11): what the teacher was shown, and questionnaire answers ---


class GuidanceShown(Envelope):
    """What the teacher's display showed after an evaluation: ``outcomes`` (success or
    failure per grid point only, as in baseline, retention and transfer), ``heatmap``
    (outcomes and the entropy map of ``entropy_seq``) or ``single`` (outcomes and the
    one suggested point). The study audit proves the protocol from these events."""

    SCHEMA_VERSION: ClassVar[int] = 2  # 2: heat_range, marked_index, instruction (None in version 1)

    kind: Literal["GuidanceShown"] = "GuidanceShown"
    schema_version: int = 2
    display: Literal["outcomes", "heatmap", "single"]
    evaluation_seq: int = Field(ge=0)
    entropy_seq: int | None = None  # the entropy map shown (heatmap), None when none was shown
    suggestion_seq: int | None = None  # the GuidanceSuggested shown, None when none was shown
    suggested_index: int | None = None
    # How it was shown (issue 21; None in older files, whose page coloured the map from 0 to
    # the formula's maximum and ringed the point in single mode only): the entropy values at
    # the colour map's two ends, the point ringed and labelled with its number, the line of text.
    heat_range: tuple[float, float] | None = None
    marked_index: int | None = None
    instruction: str | None = None


class QuestionnaireAnswered(Envelope):
    """A questionnaire answered after a phase (``lfdlog.study.questionnaires``): NASA-TLX
    (six ratings 0-100, optional 15 pairwise choices; ``score`` raw TLX,
    ``weighted_score`` weighted TLX), SUS (ten answers 1-5; ``score`` 0-100) or interview
    notes (``text``). ``simulated`` marks answers of a simulated participant."""

    kind: Literal["QuestionnaireAnswered"] = "QuestionnaireAnswered"
    instrument: Literal["nasa_tlx", "sus", "interview"]
    after_phase: str
    answers: tuple[float, ...] = ()
    pairwise: tuple[str, ...] = ()
    text: str = ""
    score: float | None = None
    weighted_score: float | None = None
    simulated: bool = False


STUDY_EVENT_CLASSES = (GuidanceShown, QuestionnaireAnswered)
# --- end of study events ---


# --- headset events (issue 12): where the headset placed the grid, and what it drew ---
# Both are reports the headset host signed (ed25519, ``lfdlog.wire.report_bytes``): the
# service records them as given, after their contracts (``lfdlog.wire``) held.

XR_METHODS = ("hit-test", "two-point")
DISPLAYS_DRAWN = ("outcomes", "heatmap", "single")


class HeadsetCalibrated(Envelope):
    """Where the headset placed the grid on the table: the pose of the *grid frame* in
    the headset's WebXR reference space (``reference_space``; metres, right-handed, y up).
    The grid frame has its origin at the grid region's ``lower`` corner, its x axis along
    the grid's columns (the task's x), its y axis up from the table and its -z axis along
    the rows (the task's y). ``orientation`` is a unit quaternion (x, y, z, w).
    ``method``: ``hit-test`` (one tap on the surface a hit test found; ``points`` empty)
    or ``two-point`` (``points``: the lower corner, then a point along the grid's x axis;
    ``position`` is the first, the orientation the yaw from the first to the second).
    ``headset_time_ns`` is the headset host's clock; ``public_key``/``signature`` its
    ed25519 signature over the report (``lfdlog.headset.check_report_signature``)."""

    kind: Literal["HeadsetCalibrated"] = "HeadsetCalibrated"
    method: Literal["hit-test", "two-point"]
    reference_space: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    points: tuple[tuple[float, float, float], ...] = ()
    user_agent: str = ""
    headset_time_ns: int = Field(ge=0)
    public_key: str
    signature: str


class HeadsetDrew(Envelope):
    """What the headset reports it drew after applying an evaluation or a suggestion:
    ``display`` (as ``GuidanceShown``: outcomes, heatmap or single), the seq of the last
    event it had applied (``drawn_seq``) and the events its drawing shows
    (``evaluation_seq``; ``entropy_seq`` for a heatmap; ``suggestion_seq`` and
    ``suggested_index`` for a single point). ``lfdlog.headset.check_drawn`` compares
    these reports with ``GuidanceShown`` (the service's intention). Signed as
    ``HeadsetCalibrated``. Schema version 2 (issue 21): how it was drawn, as
    ``GuidanceShown`` has it (``heat_range``, ``marked_index``, ``instruction``; None in
    version 1 and from a page that sends report version 1) and the wire report's
    version (``report_version``, which its signature covers)."""

    SCHEMA_VERSION: ClassVar[int] = 2

    kind: Literal["HeadsetDrew"] = "HeadsetDrew"
    schema_version: int = 2
    display: Literal["outcomes", "heatmap", "single"]
    drawn_seq: int = Field(ge=0)
    evaluation_seq: int = Field(ge=0)
    entropy_seq: int | None = None
    suggestion_seq: int | None = None
    suggested_index: int | None = None
    heat_range: tuple[float, float] | None = None
    marked_index: int | None = None
    instruction: str | None = None
    report_version: int = Field(default=1, ge=1)
    headset_time_ns: int = Field(ge=0)
    public_key: str
    signature: str


HEADSET_EVENT_CLASSES = (HeadsetCalibrated, HeadsetDrew)
HEADSET_KINDS = frozenset({"HeadsetCalibrated", "HeadsetDrew"})
# --- end of headset events ---


class SessionRecovered(Envelope):
    """Written by ``lfdlog recover`` after the events it copied from a cut-off or damaged
    file, and signed by the recovering host's key when it has one: the chain itself, not
    the file's unsigned metadata, says that this is a recovered copy. ``source_sha256``
    and ``source_size``: the source file; ``last_seq``: the last seq copied (-1: none);
    ``last_signed_seq``: the last seq a signature in the source covered (-1: none), so the
    events after it are named as unsigned; ``source_end``: where the source ended;
    ``lost``: damaged records skipped. Only a ``ChainSigned`` (the recovering host's) or
    another ``SessionRecovered`` may follow it."""

    kind: Literal["SessionRecovered"] = "SessionRecovered"
    source_sha256: str
    source_size: int = Field(ge=0)
    source_end: str
    last_seq: int = Field(ge=-1)
    last_signed_seq: int = Field(ge=-1)
    lost: tuple[str, ...] = ()
    tool_version: str = ""


# Spelled out (not Union[EVENT_CLASSES]) so type checkers narrow an event by its kind;
# EVENT_CLASSES is read off it, so the two can never disagree.
Event = Annotated[
    Union[
        SessionStarted,
        PhaseChanged,
        DemonstrationRecorded,
        DemonstrationDiscarded,
        ModelFitted,
        PolicyEvaluated,
        EntropyMapComputed,
        GuidanceSuggested,
        SessionEnded,
        JoystickSampled,
        RobotStateSampled,
        ChainSigned,
        JointStateSampled,  # issue 23: an arm's joints
        GuidanceShown,  # study events
        QuestionnaireAnswered,
        HeadsetCalibrated,  # headset events
        HeadsetDrew,
        SessionRecovered,  # written by recover
        DemonstrationRefused,  # issue 22: a demonstration refused for its size
        CommandNotFollowed,  # issue 23: what the arm could not follow
        PrimitiveFitted,  # issue 24: the ProMP family's fit
    ],
    Field(discriminator="kind"),
]
EVENT_CLASSES: tuple[type[Envelope], ...] = get_args(get_args(Event)[0])  # the union above, in its order
EVENT_TYPES: dict[str, type[Envelope]] = {cls.model_fields["kind"].default: cls for cls in EVENT_CLASSES}
DEVICE_KINDS = frozenset({"JoystickSampled", "RobotStateSampled", "JointStateSampled"})
# Kinds whose payloads follow from the demonstrations and the settings (the audit's subject).
DERIVED_KINDS = ("ModelFitted", "PrimitiveFitted", "PolicyEvaluated", "EntropyMapComputed", "GuidanceSuggested")
FIT_KINDS = ("ModelFitted", "PrimitiveFitted")  # a fit of either learner family
VOLATILE_FIELDS = frozenset({"fit_s"})
ENVELOPE_FIELDS = frozenset(Envelope.model_fields) - {"kind"}  # kind names the payload's type


def payload(event: Envelope) -> dict[str, Any]:
    """The event's kind-specific fields (no envelope), JSON-ready."""
    return event.model_dump(mode="json", exclude=set(ENVELOPE_FIELDS))
