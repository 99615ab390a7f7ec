"""The memory of one robot's trajectory: every part of the filter that remembers earlier steps.

A filter step is a function of its arguments and of one :class:`RobotState`: the scan fusion
(recent scans), the obstacle tracker (velocity estimates), the deadlock monitor (recent
positions), the segment tracker (label-free tracks), the label map (compact ids), the gatekeeper
(its committed backup), the trap planner (its committed escape) and the free-space gate (the
previous scan). Everything else a filter
holds (settings, solvers, the look-ahead's candidates) is shared by all robots and never changes
during a trajectory.

The single path (:meth:`~safety_filter.filter.CPVolumeCBFFilter.filter_point_cloud`) runs on the
filter's own state; the batch path gives robot ``e`` its own copy (made from the single one on
first use), and both hand it to the same stages (:mod:`safety_filter.pipeline`).
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass, field, replace
from typing import Any

from safety_filter.perception.labels import LabelMap


@dataclass
class RobotState:
    """One trajectory's memory (each part None when its stage is off)."""

    #: Recent scans (``ray_window`` / ``fusion_scans``): ``ScanFusion``.
    fusion: Any = None
    #: Recent positions and the escape (``deadlock="circulation"``): ``DeadlockMonitor``.
    monitor: Any = None
    #: Velocity estimates (``motion="tracked"``): ``ObstacleTracker``.
    tracker: Any = None
    #: The committed backup maneuver (``gatekeeper``): ``Gatekeeper``.
    gatekeeper: Any = None
    #: The committed escape (``trap_horizon``): ``TrapEscape``.
    trap: Any = None
    #: Sensor labels made compact, stable over the trajectory.
    labels: LabelMap = field(default_factory=LabelMap)
    #: Label-free tracks of the scan's own segments (``perception="segments"``):
    #: ``SegmentTracker``.
    segments: Any = None
    #: The previous scan, against which new hits are tested (``free_space_gate``):
    #: ``FreeSpaceGate``.
    free_space: Any = None
    #: The look-ahead's ``walls`` prediction, which reads this trajectory's tracker (its turn
    #: rates): ``WallPrediction``; None: reflections. Keeps no history of its own.
    prediction: Any = None

    @classmethod
    def from_config(cls, cfg: Any, dt: float, radius: float, u_low: Any, u_high: Any,
                    weight: Any, max_range: float | None = None) -> RobotState:
        """The parts ``cfg`` (a ``FilterConfig``) turns on, each built from its section.

        ``radius``: the robot's largest semi-axis (m); ``weight``: the QP weight's diagonal;
        ``max_range``: the sensor's (label-free perception only).
        """
        sections = cfg.sections
        state = cls()
        if cfg.ray_window > 0 or cfg.fusion_scans > 0:
            from safety_filter.perception.denoise import ScanFusion

            state.fusion = ScanFusion.from_section(sections.perception)
        if cfg.motion == "tracked":
            from safety_filter.perception.tracking import ObstacleTracker

            state.tracker = ObstacleTracker.from_section(sections.tracking, dt)
        if cfg.perception == "segments":
            from safety_filter.perception.segmentation import SegmentTracker

            # An id is reused only once nothing downstream holds the old track's: the fusion's
            # scans and the velocity fit's window (dropped after that many scans unseen).
            state.segments = SegmentTracker.from_section(
                sections.tracking, dt, reuse_after=max(cfg.fusion_scans, cfg.track_window) + 1)
        if cfg.free_space_gate > 0:
            from safety_filter.perception.free_space import FreeSpaceGate

            # Pose and range errors between two scans, plus the farthest an obstacle moves.
            margin = cfg.free_space_gate + cfg.max_obstacle_speed * dt
            state.free_space = FreeSpaceGate(margin, cfg.ray_window, float(max_range))
        if cfg.deadlock == "circulation":
            from safety_filter.deadlock import DeadlockMonitor

            state.monitor = DeadlockMonitor.from_section(sections.deadlock, dt)
        if cfg.trap_horizon > 0:
            from safety_filter.trap import TrapEscape

            state.trap = TrapEscape.from_section(sections.trap, sections.evasion, dt, radius,
                                                 u_low, u_high)
        if cfg.gatekeeper:
            from safety_filter.evasion import Gatekeeper

            state.gatekeeper = Gatekeeper.from_section(sections.gatekeeper, sections.evasion,
                                                       dt, radius, u_low, u_high, weight)
        if cfg.prediction != "reflect" and cfg.evasion_horizon > 0:
            from safety_filter.prediction import WallPrediction

            # Every part that looks ahead reads this trajectory's turn rates (a copy for the
            # batch path keeps the links: deepcopy copies the tracker once, for all three).
            state.prediction = WallPrediction(state.tracker,
                                              reach=cfg.prediction == "walls-reach")
            for part in (state.gatekeeper, state.trap):
                if part is not None:
                    part.prediction = state.prediction
        return state

    def given_obstacles(self) -> None:
        """The next step is on obstacles the caller gives, not on this trajectory's tracks.

        ``filter`` and ``filter_batch`` take ellipses: the ``walls`` predictions then have no
        turn rates of their own (each obstacle goes straight at the velocity given), not the
        tracks' last.
        """
        if self.prediction is not None and self.tracker is not None:
            self.tracker.last_turn_rates = None

    def parts(self) -> tuple[Any, ...]:
        """Every part, None for those that are off."""
        return (self.fusion, self.monitor, self.tracker, self.gatekeeper, self.trap, self.labels,
                self.segments, self.free_space)

    def reset(self) -> None:
        """Start a new trajectory: every part forgets its history."""
        for part in self.parts():
            if part is not None:
                part.reset()

    def fresh_copies(self, count: int) -> list[RobotState]:
        """``count`` independent states for the batch path, each a reset copy of this one.

        The parts of this state are reset first (all but the label map; the copies get new
        maps): the batch's trajectories begin when they are made, and so does this one (as the
        filter has always done).
        """
        template = replace(self, labels=LabelMap())
        template.reset()
        return [deepcopy(template) for _ in range(count)]


__all__ = ["RobotState"]
