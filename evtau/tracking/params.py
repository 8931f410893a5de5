"""Configuration of the line tracker (paper Section III) and of its per-line EKF.

Distances are in pixels of the tracker's Hough space (centred on the principal point); times of
the event stream in milliseconds of stream time (event timestamps, not wall time).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from evtau._configbase import ConfigError, Section, param

__all__ = [
    "Algorithm1Config",
    "DetectorConfig",
    "EkfConfig",
    "FramesConfig",
    "LossConfig",
    "PatternConfig",
    "TrackerConfig",
]


@dataclass(frozen=True)
class Algorithm1Config(Section):
    """Algorithm 1: the event-by-event tracker (paper Section III-A): prototypes, the buffer B_l,
    its Hough-centroid fit and the rate limits of its increments (``tracker.algorithm1``)."""

    n_prototypes: int = param(6, "Prototype events per line, N_P", ge=2, le=64)
    buffer_size: int = param(
        20, "Buffer B_l of events per line, |B_l|", ge=2, le=1024, kernel="BUFSIZE"
    )
    consistency_px: float = param(
        2.5,
        "belongToLine: |ρe − ρl| at θl below this assigns the event to line l",
        unit="px",
        gt=0.0,
        kernel="GATE",
    )
    prototype_near_px: float = param(
        8.0,
        "nearToAnyPrototype: Manhattan distance to the nearest prototype below this replaces it",
        unit="px",
        gt=0.0,
        kernel="NEAR",
    )
    prototype_spacing_px: float = param(
        16.0,
        "fitsIn: a new prototype must be farther than this (Manhattan) from every prototype",
        unit="px",
        gt=0.0,
        kernel="SPACING",
    )
    prototype_reach_px: float = param(
        40.0,
        "fitsIn: a new prototype must also lie within this (Manhattan) of the nearest prototype "
        "(the support grows along the segment, not onto its infinite extension)",
        unit="px",
        gt=0.0,
        kernel="REACH",
    )
    crossing_margin_px: float = param(
        2.0,
        "An event consistent with one line but within this beyond another line's gate is "
        "discarded (where strokes cross)",
        unit="px",
        ge=0.0,
        kernel="MARGIN",
    )
    max_per_prototype: int = param(
        4, "Bound on the entries of B_l coming from the same prototype", ge=1, le=1024
    )
    aging_ms: float = param(
        50.0,
        "Prototypes and buffer entries older than this (stream time) are deleted",
        unit="ms",
        gt=0.0,
        kernel="AGING",
    )
    min_fit_spread_px: float = param(
        4.0,
        "θ of B_l is estimated only when its events spread at least this (std along the line)",
        unit="px",
        gt=0.0,
        kernel="SPREAD2",
        squared=True,
    )
    max_fit_residual_px: float = param(
        1.0,
        "B_l moves the EKF only while it is line-like: the std of its events across the line "
        "(within each edge when it holds both polarities, within its majority polarity when "
        "not) at most this; clutter crossing the gate at an angle fills the gate's width",
        unit="px",
        gt=0.0,
        kernel="MAXRESID",
    )
    fit_residual_factor: float = param(
        2.5,
        "… and at most this many times the line's own usual std across it (B_l's, averaged "
        "over the last ten aging_ms while tracked): a hovering line's B_l is tight, and events "
        "off it within max_fit_residual_px are not its line",
        gt=0.0,
        kernel="RESIDFACTOR",
    )
    min_fit_residual_px: float = param(
        0.3,
        "… but that gate is never tighter than this (std across the line)",
        unit="px",
        gt=0.0,
        kernel="MINRESID",
        squared=True,
    )
    min_fit_events: int = param(
        8,
        "B_l moves the EKF only once it holds at least this many events",
        ge=2,
        le=1024,
        kernel="MINFIT",
    )
    max_step_deg: float = param(
        10.0,
        "A centroid θ jump larger than this is a re-anchoring, not a motion",
        unit="deg",
        gt=0.0,
        kernel="MAXSTEP",
    )
    max_rate_deg_s: float = param(
        90.0,
        "The fused line turns at most this fast by event-by-event increments (a vehicle's yaw "
        "rate is bounded; a line B_l slides along a curved contour turns faster)",
        unit="deg/s",
        gt=0.0,
        kernel="RATETH",
    )
    max_rate_px_s: float = param(
        250.0, "… and shifts at most this fast (ρ)", unit="px/s", gt=0.0, kernel="RATERH"
    )
    rate_slack_deg: float = param(
        2.0,
        "How far the fused line may lead its rate-limited reference, θ",
        unit="deg",
        gt=0.0,
        kernel="SLACKTH",
    )
    rate_slack_px: float = param(2.0, "… and ρ", unit="px", gt=0.0, kernel="SLACKRH")
    max_excess_px: float = param(
        10.0,
        "Motion requested beyond the budget (Hough distance |Δθ|·theta_scale_px + |Δρ|, decaying "
        "over aging_ms) past which the line is lost",
        unit="px",
        gt=0.0,
        kernel="EXCESS",
    )
    max_step_px: float = param(
        1.0,
        "A centroid ρ jump larger than this is a re-anchoring, not a motion",
        unit="px",
        gt=0.0,
        kernel="MAXSTEPRH",
    )

    def check(self) -> None:
        if self.buffer_size < self.n_prototypes:
            raise ConfigError(
                f"buffer_size = {self.buffer_size} is out of range; allowed ≥ n_prototypes "
                f"({self.n_prototypes})"
            )
        if self.max_per_prototype > self.buffer_size:
            raise ConfigError(
                f"max_per_prototype = {self.max_per_prototype} is out of range; allowed ≤ "
                f"buffer_size ({self.buffer_size})"
            )
        if self.min_fit_events > self.buffer_size:
            raise ConfigError(
                f"min_fit_events = {self.min_fit_events} is out of range; allowed ≤ buffer_size "
                f"({self.buffer_size})"
            )
        if self.prototype_reach_px <= self.prototype_spacing_px:
            raise ConfigError(
                f"prototype_reach_px = {self.prototype_reach_px:g} is out of range; allowed > "
                f"prototype_spacing_px ({self.prototype_spacing_px:g})"
            )


@dataclass(frozen=True)
class FramesConfig(Section):
    """The event-frame tracker (paper Section III-B): frames, their Hough, the association of
    candidates to lines and the EKF update's gate (``tracker.frames``)."""

    frame_stride: int = param(
        0,
        "New events between two event frames (0: frame_events, i.e. disjoint frames)",
        ge=0,
        kernel="STRIDE",
    )
    frame_interval_ms: float = param(
        5.0,
        "When events are sparse, an event frame is also made after this much stream time "
        "(the ring not yet full or the stride not yet reached)",
        unit="ms",
        gt=0.0,
        kernel="FINTERVAL",
    )
    frame_max_age_ms: float = param(
        20.0,
        "A timed frame holds the ring's events of this last stream time only (no motion smear)",
        unit="ms",
        gt=0.0,
        kernel="FMAXAGE",
    )
    frame_min_new_events: int = param(
        50,
        "New frame-stream events a timed frame needs since the previous frame",
        ge=1,
        kernel="FMINNEW",
    )
    hough_theta_deg: float = param(
        0.5, "Hough θ resolution", unit="deg", gt=0.0, le=10.0, kernel="DTH"
    )
    hough_rho_px: float = param(1.0, "Hough ρ resolution", unit="px", gt=0.0, le=20.0, kernel="DRH")
    assoc_gate_theta_deg: float = param(
        4.0,
        "Association gate in θ between a tracked line and a frame candidate",
        unit="deg",
        gt=0.0,
        kernel="GTH",
    )
    assoc_gate_rho_px: float = param(
        6.0,
        "Association gate in ρ between a tracked line and a frame candidate",
        unit="px",
        gt=0.0,
        kernel="GRH",
    )
    innovation_gate: float = param(
        3.0,
        "A tracked line is updated by an event-frame candidate only within this many standard "
        "deviations of the innovation (Mahalanobis distance, S = P + R + floor²)",
        gt=0.0,
        kernel="INNOV2",
        squared=True,
    )
    innovation_floor_px: float = param(
        1.0,
        "Floor of the innovation's std in ρ (and in θ, divided by theta_scale_px), so that a "
        "line the frames just pinned down can still follow its motion",
        unit="px",
        ge=0.0,
        kernel="INNOVFLOOR",
    )
    segment_margin_px: float = param(
        5.0,
        "Where the lines' segments are known (a pattern's projection), only the pixels along a "
        "line's segment, carried by the pattern's similarity and widened by this at both ends, "
        "vote in its event-frame Hough, and a lost line held by its pattern may be re-acquired on "
        "one edge of its stroke there (0: the whole line votes; so it does with "
        "rigid_tolerance_deg = 0, the segments moving with the rigid pattern)",
        unit="px",
        ge=0.0,
        kernel="SEGMARGIN",
    )
    segment_min_votes: int = param(
        8,
        "Votes a Hough cluster needs to be a candidate when only a segment votes (it gets a "
        "fraction of the whole line's votes, its clutter that fraction too)",
        ge=2,
        kernel="SEGMINVOTES",
    )
    segment_line_tolerance_px: float = param(
        3.0,
        "A given segment's endpoints must lie within this of their line",
        unit="px",
        gt=0.0,
    )
    theta_scale_px: float = param(
        100.0,
        "Weight of θ in the Manhattan Hough distance |Δθ|·s + |Δρ|",
        unit="px/rad",
        gt=0.0,
        kernel="SCALE",
    )
    frame_min_votes: int = param(
        12,
        "Votes a Hough cluster needs to be a candidate (the whole line votes)",
        ge=2,
        kernel="MINVOTES",
    )
    stroke_max_width_px: float = param(
        12.0,
        "Two parallel Hough peaks at most this far apart in ρ are the two edges of one stroke "
        "(observed at their midpoint)",
        unit="px",
        ge=0.0,
        kernel="PAIRMAX",
    )
    stroke_pair_polarity: float = param(
        0.5,
        "Two Hough peaks pair into a stroke only when both are pure (|mean polarity of their "
        "pixels| ≥ this, ON = +1, OFF = −1) of opposite polarities, or both mixed: a moving "
        "stroke's edges have opposite polarities (> 1 disables)",
        ge=0.0,
        kernel="PAIRPOL",
    )
    stroke_width_gain: float = param(
        0.3,
        "Gain of the running estimate of a stroke's half width (it widens the consistency gate)",
        gt=0.0,
        le=1.0,
        kernel="HWGAIN",
    )


@dataclass(frozen=True)
class LossConfig(Section):
    """Health, loss and re-acquisition of a line (``tracker.loss``)."""

    stale_age_ms: float = param(
        100.0,
        "A line whose newest accepted event is older than this is stale (still tracked: a still "
        "camera makes no events)",
        unit="ms",
        gt=0.0,
    )
    lost_age_ms: float = param(
        300.0,
        "A line silent this long while other lines accept events (the camera moves, the line "
        "does not show) is lost",
        unit="ms",
        gt=0.0,
        kernel="LOSTAGE",
    )
    lost_std_px: float = param(
        5.0,
        "A line whose ρ standard deviation exceeds this is lost",
        unit="px",
        gt=0.0,
        kernel="LOSTVAR",
        squared=True,
    )
    lost_missed_frames: int = param(
        5,
        "A line no event frame confirmed this many frames in a row is lost, unless its events "
        "still fill B_l and its rigid pattern puts it where it is (within pattern_gate_px)",
        ge=1,
        kernel="LOSTMISS",
    )
    thin_max_separation_px: float = param(
        1.0,
        "A line whose buffer B_l holds both polarities with their mean ρ closer than this, each "
        "polarity spreading less than this across the line, is thin (a stroke's edges are 2w "
        "apart): its lone Hough peaks observe it",
        unit="px",
        gt=0.0,
        kernel="THINSEP",
    )
    thin_evidence_frames: int = param(
        3, "… at this many event frames in a row (B_l read at each frame)", ge=1, kernel="THINEVID"
    )
    thin_line_frames: int = param(
        40,
        "Fallback for a line whose B_l never holds both polarities: after this many event frames "
        "of lone edges and never a pair it is a thin line or a step edge",
        ge=1,
        kernel="THINFRAMES",
    )
    unknown_half_width_px: float = param(
        4.0,
        "Before a line's stroke width is known, a lone edge within this of the line is support only; "
        "farther, it observes the nearest centre a stroke of this half width allows",
        unit="px",
        ge=0.0,
        kernel="UNKHW",
    )
    edge_observation_std_px: float = param(
        0.5,
        "Extra ρ noise of a stroke's centre observed from one edge shifted by the half width",
        unit="px",
        ge=0.0,
        kernel="EDGEVAR",
        squared=True,
    )
    min_extent_ratio: float = param(
        0.4,
        "A frame candidate whose pixels extend along the line less than this share of the line's "
        "running extent is not the line (a curved contour's tangent, a blob)",
        ge=0.0,
        le=1.0,
        kernel="MINEXTENT",
    )
    extent_gain: float = param(
        0.1,
        "Gain of the running extent of a line's frame candidates",
        gt=0.0,
        le=1.0,
        kernel="EXTGAIN",
    )
    reacquire_gate_factor: float = param(
        2.0,
        "Association gates of a lost line are widened by this factor",
        ge=1.0,
        le=10.0,
        kernel="WIDEN",
    )
    support_window_ms: float = param(
        50.0, "Time constant of the support-rate average", unit="ms", gt=0.0
    )


@dataclass(frozen=True)
class PatternConfig(Section):
    """The tracked lines as one rigid pattern (``tracker.pattern``)."""

    rigid_tolerance_deg: float = param(
        2.0,
        "The tracked lines are one rigid pattern: a lost line is not re-acquired on a candidate "
        "whose θ turned from the line's start by more than this beyond the median turn of the "
        "other tracked lines, a tracked line turned by more than twice this is lost, and a lost "
        "line is held where the other lines put it (0 disables: lines picked from unrelated "
        "objects)",
        unit="deg",
        ge=0.0,
        kernel="RIGID",
    )
    pattern_gate_px: float = param(
        2.5,
        "A lost line held where its rigid pattern puts it is re-acquired only on a candidate "
        "within this of there (in ρ; θ: rigid_tolerance_deg); 0: within the innovation gate "
        "from the start. A tracked line whose B_l holds min_fit_events and that is within this "
        "(and rigid_tolerance_deg) of where its pattern puts it survives missed event frames "
        "(lost_missed_frames; 0 here or there: it does not)",
        unit="px",
        ge=0.0,
        kernel="RIDERH",
    )
    pattern_hold_ms: float = param(
        200.0,
        "… for this long after its last update; then within the innovation gate grown with "
        "the time since",
        unit="ms",
        ge=0.0,
        kernel="RIDEHOLD",
    )


@dataclass(frozen=True)
class DetectorConfig(Section):
    """The detector that proposes candidate lines to the operator (``tracker.detector``)."""

    detect_min_votes: int = param(30, "Votes a line needs to be proposed by the detector", ge=2)
    detect_max_lines: int = param(16, "Most lines the detector proposes", ge=1, le=256)


@dataclass(frozen=True)
class TrackerConfig(Section):
    """Event-by-event (Algorithm 1) and event-frame line trackers, their keys nested by concern:
    ``tracker.algorithm1``, ``.frames``, ``.loss``, ``.pattern``, ``.detector``."""

    gamma_e: float = param(
        0.6, "Share of events sent to the event-by-event tracker, γe", ge=0.0, le=1.0
    )
    gamma_i: float = param(
        0.4, "Share of events sent to the event-frame tracker, γi", ge=0.0, le=1.0
    )
    frame_events: int = param(2000, "Event frame = the last N events (a count window)", ge=10)
    seed: int = param(0, "Seed of the random event split", ge=0)
    algorithm1: Algorithm1Config = field(default_factory=Algorithm1Config)
    frames: FramesConfig = field(default_factory=FramesConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    pattern: PatternConfig = field(default_factory=PatternConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def check(self) -> None:
        if self.gamma_e + self.gamma_i > 1.0 + 1e-12:
            raise ConfigError(
                f"gamma_e + gamma_i = {self.gamma_e + self.gamma_i:g} is out of range; "
                "allowed at most 1 (the two streams are disjoint)"
            )
        if self.frames.frame_stride > self.frame_events:
            raise ConfigError(
                f"frames.frame_stride = {self.frames.frame_stride} is out of range; allowed ≤ "
                f"frame_events ({self.frame_events}) (0: frame_events)"
            )


@dataclass(frozen=True)
class EkfConfig(Section):
    """One EKF per line over (θ, ρ)."""

    observation_reliability: float = param(
        2.0,
        "How much more reliable observations are than predictions (variance ratio)",
        gt=0.0,
        kernel="REL",
    )
    prediction_std_theta_deg: float = param(
        0.02,
        "Process noise of one event-by-event prediction, θ",
        unit="deg",
        gt=0.0,
        kernel="QTH",
        squared=True,
    )
    prediction_std_rho_px: float = param(
        0.05,
        "Process noise of one event-by-event prediction, ρ",
        unit="px",
        gt=0.0,
        kernel="QRH",
        squared=True,
    )
    min_observation_std_theta_deg: float = param(
        0.05,
        "Floor of the event-frame observation noise, θ",
        unit="deg",
        gt=0.0,
        kernel="RMINTH",
        squared=True,
    )
    min_observation_std_rho_px: float = param(
        0.1,
        "Floor of the event-frame observation noise, ρ",
        unit="px",
        gt=0.0,
        kernel="RMINRH",
        squared=True,
    )
    initial_std_theta_deg: float = param(
        1.0, "Standard deviation of an initial (given) line, θ", unit="deg", gt=0.0
    )
    initial_std_rho_px: float = param(
        2.0, "Standard deviation of an initial (given) line, ρ", unit="px", gt=0.0
    )
