"""People tracking for the real robot: per-frame detections in, confirmed tracks out.

The paper's robot (Section VII) detects people in every LiDAR frame and tracks them with
Norfair. :class:`PeopleTracker` does the same with ``norfair-enough``, the maintained fork of
Norfair (same algorithm and ``norfair`` import name; upstream Norfair pins ``numpy<2``, which
this package cannot use). Each detection is one point, the person's position in the world
frame; each track carries a constant-velocity Kalman filter (Norfair's
``OptimizedKalmanFilter``), and detections are associated with tracks greedily by Euclidean
distance to the tracks' predicted positions, closest pair first, up to a gating distance
(Norfair's matching: it avoids the forced long matches a global assignment can make to lower
the total cost).

Frames and time
    Norfair counts time in frames. :meth:`PeopleTracker.update` takes the frame's time ``t``
    (seconds, any monotonic clock, strictly increasing; ``ValueError`` otherwise) and the
    detections. A gap of about ``k`` frame periods since the previous call counts as ``k - 1``
    frames without detections (dropped LiDAR frames are misses) followed by this frame; any
    shorter gap, early frames included, counts as one frame. The filter's velocity is per
    frame, so velocities are reported as that divided by ``frame_period``: jittery frame
    times make them approximate.

Track life (Norfair's hit counter)
    A detection no track claims starts a candidate. Each frame a track or candidate is
    matched its counter rises by one (to at most ``max_missed_frames``); each frame it is not,
    it falls by one. A candidate becomes a confirmed track, gets its id and is reported once
    the counter reaches ``min_hits`` (``min_hits`` consecutive detections), so a false
    detection that does not recur is never reported. A confirmed track starts with the full
    allowance of ``max_missed_frames``: it is reported (at its predicted position, with
    ``missed`` counting the frames) through that many consecutive missed frames, so a short
    occlusion keeps its id, and dropped at the next miss. Each detection after a gap restores
    one frame of the allowance, so a track that reappears after ``g`` missed frames survives
    only ``max_missed_frames - g + h`` further misses after ``h`` detections, until the
    allowance is full again.

Ids are positive integers, unique for the life of a :class:`PeopleTracker` (also across
:meth:`PeopleTracker.reset`), so :meth:`PeopleTracker.as_controller_people` can go straight
to :meth:`drmpc.runtime.Controller.tick`, which starts a fresh history for an id it has not
seen. The tracker is not thread-safe (one per sensor, called from one thread).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from norfair import Detection, OptimizedKalmanFilterFactory, TrackedObject, Tracker
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ["PeopleTracker", "Track", "TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    """Association, track life and filter noise of a :class:`PeopleTracker`.

    Attributes:
        frame_period: seconds between detection frames; ``None`` (the default) takes the
            interval between the first two frames, so a tracker updated at 10 Hz (a LiDAR)
            or at the controller's 4 Hz counts frames correctly without being told. Track
            life is counted in frames of this length.
        gating_distance: metres; a detection farther than this from a track's predicted
            position is never matched to it (1.0: a walking person moves about 0.15 m per
            frame at 10 Hz, so this covers several frames of prediction error after an
            occlusion; two people closer than this are told apart by the closest-first
            matching).
        max_missed_frames: consecutive frames without a detection that a steadily
            detected track survives (10: 1 s at 10 Hz, a person passing behind another);
            it is dropped at the next miss. Norfair's ``hit_counter_max``.
        min_hits: consecutive detections before a candidate becomes a confirmed, reported
            track (3: a LiDAR false positive rarely recurs in the same place three frames
            running; 0.2 s of delay at 10 Hz). At most ``max_missed_frames``, as Norfair's
            counter caps there. Norfair's ``initialization_delay`` is ``min_hits - 1``.
        measurement_std: standard deviation in metres of a detection's position (0.1, a
            LiDAR leg/body detector's centroid); Norfair's ``R = measurement_std**2``.
        acceleration_std: standard deviation in metres per second squared of a person's
            unmodelled acceleration (1.0: walking people change velocity over about a
            second; with 0.1 m detection noise two people crossing through the same point
            keep their ids, where 2.0 swapped them in 4 of 50 seeded runs, and a 90 degree
            turn at 1.2 m/s lags by at most 0.2 m);
            Norfair's ``Q = (acceleration_std * frame_period**2)**2``, the per-frame
            velocity variance it adds each update. Larger follows turns sooner, smaller
            gives smoother velocities.
        initial_speed_std: metres per second; prior uncertainty of a new track's velocity,
            which starts at zero (1.5: walking speeds); Norfair's initial velocity variance
            ``(initial_speed_std * frame_period)**2``.
        history_length: positions kept per track, newest last (50: 5 s at 10 Hz, more than
            the state's H = 7 past positions).
    """

    frame_period: float | None = None
    gating_distance: float = 1.0
    max_missed_frames: int = 10
    min_hits: int = 3
    measurement_std: float = 0.1
    acceleration_std: float = 1.0
    initial_speed_std: float = 1.5
    history_length: int = 50

    def __post_init__(self) -> None:
        if self.frame_period is not None:
            value = self.frame_period
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(
                    f"TrackerConfig.frame_period must be a positive number or None, got {value!r}"
                )
        for name in (
            "gating_distance",
            "measurement_std",
            "acceleration_std",
            "initial_speed_std",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"TrackerConfig.{name} must be a positive number, got {value!r}")
        for name in ("max_missed_frames", "min_hits", "history_length"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(
                    f"TrackerConfig.{name} must be an integer of at least 1, got {value!r}"
                )
        if self.min_hits > self.max_missed_frames:
            raise ValueError(
                f"TrackerConfig.min_hits ({self.min_hits}) must be at most max_missed_frames "
                f"({self.max_missed_frames}): the hit counter never rises above it"
            )


@dataclass(frozen=True, eq=False)
class Track:
    """One confirmed person track after a frame (compared by identity: it holds an array).

    Attributes:
        id: the track's id, a positive integer never reused by its tracker.
        position: filtered ``(x, y)`` in metres, world frame; while ``missed > 0`` the
            constant-velocity prediction.
        velocity: estimated ``(vx, vy)`` in metres per second, world frame.
        age: frames since the track's first detection (0 on that frame).
        missed: consecutive frames up to this one without a matched detection (0: matched
            in this frame).
        history: read-only ``(k, 3)`` array of ``(t, x, y)`` rows, one per frame since the
            first detection (frames before confirmation included), oldest first, at most
            ``history_length``; the last row is ``(t, *position)``. Frames without a
            detection hold the prediction.
    """

    id: int
    position: tuple[float, float]
    velocity: tuple[float, float]
    age: int
    missed: int
    history: FloatArray


class PeopleTracker:
    """Multi-person tracker over world-frame point detections (Norfair underneath).

    Args:
        config: tracking parameters; ``None``: the defaults of :class:`TrackerConfig`.

    Example:
        Every LiDAR frame (10 Hz) updates the tracker; the controller, on its own timer
        (every 0.2 s on the paper's robot), takes the latest tracks stamped with their
        frame's time::

            tracker.update(frame_time, detections_xy)  # per frame
            controller.tick(  # per control tick
                now, pose, None, tracker.as_controller_people(), people_stamp=tracker.time
            )
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        self._id_offset = 0
        self._period: float | None = self.config.frame_period
        self._tracker: Tracker | None = None if self._period is None else self._new_tracker()
        self._pending: tuple[float, FloatArray | None] | None = None
        self._histories: dict[int, deque[tuple[float, float, float]]] = {}
        self._t: float | None = None
        self._tracks: list[Track] = []

    @property
    def frame_period(self) -> float | None:
        """Seconds per frame: the configured one, else the first interval (``None`` before)."""
        return self._period

    def _new_tracker(self) -> Tracker:
        c = self.config
        period = self._period
        assert period is not None
        filters = OptimizedKalmanFilterFactory(
            R=c.measurement_std**2,
            Q=(c.acceleration_std * period**2) ** 2,
            # A new track's position is its first detection, as uncertain as any detection.
            pos_variance=c.measurement_std**2,
            pos_vel_covariance=0.0,
            vel_variance=(c.initial_speed_std * period) ** 2,
        )
        return Tracker(
            distance_function="euclidean",
            distance_threshold=c.gating_distance,
            hit_counter_max=c.max_missed_frames,
            initialization_delay=c.min_hits - 1,
            filter_factory=filters,
            # Histories are kept here, one per frame; Norfair's sparse past detections
            # would only cost time.
            past_detections_length=0,
        )

    @property
    def time(self) -> float | None:
        """Time of the last frame, ``None`` before the first (or after :meth:`reset`)."""
        return self._t

    @property
    def tracks(self) -> list[Track]:
        """The confirmed tracks after the last frame, by id (a copy of the list)."""
        return list(self._tracks)

    def reset(self) -> None:
        """Drop every track and candidate and start a new timeline; ids are not reused."""
        if self._tracker is not None:
            self._id_offset += self._tracker.total_object_count
        self._period = self.config.frame_period
        self._tracker = None if self._period is None else self._new_tracker()
        self._pending = None
        self._histories = {}
        self._t = None
        self._tracks = []

    def update(self, t: float, detections: ArrayLike | None) -> list[Track]:
        """Advance to the frame at time ``t`` with its detections.

        Args:
            t: the frame's time in seconds; must be finite and later than the previous
                frame's.
            detections: an ``(n, 2)`` array (or sequence of pairs) of detected people's
                ``(x, y)`` in metres, world frame, possibly with misses and false
                positives; ``None`` or empty: nobody was detected in this frame.

        Returns:
            The confirmed tracks after this frame, sorted by id (also :attr:`tracks`).

        Raises:
            ValueError: ``t`` is not finite or not after the previous frame's time, or
                ``detections`` has the wrong shape or a non-finite entry. Nothing changes.
        """
        t = _frame_time(t)
        points = _detection_points(detections)
        if self._t is not None and not t > self._t:
            raise ValueError(
                f"t = {t!r} is not after the previous frame's t = {self._t!r}: frame times "
                "must increase (call reset() to start a new timeline)"
            )
        if self._tracker is None:
            # Frame period from the timestamps: the first frame waits for the second.
            if self._pending is None:
                self._pending, self._t = (t, points), t
                return []
            first_t, first_points = self._pending
            self._period = t - first_t
            self._tracker = self._new_tracker()
            self._pending = None
            self._step(first_t, first_points)
        period = self._period
        assert period is not None
        if self._t is not None:
            frames = max(1, round((t - self._t) / period))
            # After max_missed_frames + 1 empty frames every track and candidate is gone,
            # so a longer gap needs no more of them.
            skipped = min(frames - 1, self.config.max_missed_frames + 1)
            for i in range(1, skipped + 1):
                self._step(self._t + i * period, None)
        active = self._step(t, points)
        self._t = t
        self._tracks = sorted((self._track(o) for o in active), key=lambda tr: tr.id)
        return list(self._tracks)

    def as_controller_people(self) -> FloatArray:
        """The last frame's confirmed tracks as ``(id, x, y)`` rows for ``Controller.tick``.

        Returns:
            An ``(n, 3)`` float array (``(0, 3)`` with no tracks), sorted by id.
        """
        rows = np.zeros((len(self._tracks), 3))
        for i, tr in enumerate(self._tracks):
            rows[i] = (tr.id, tr.position[0], tr.position[1])
        return rows

    def _step(self, t: float, points: FloatArray | None) -> list[TrackedObject]:
        """One Norfair frame, then one history entry for every live track and candidate."""
        assert self._tracker is not None
        dets = None if points is None else [Detection(p[np.newaxis, :]) for p in points]
        active = self._tracker.update(detections=dets)
        histories: dict[int, deque[tuple[float, float, float]]] = {}
        for obj in self._tracker.tracked_objects:
            if not obj.hit_counter_is_positive:
                continue  # dead; Norfair removes it at the start of its next update
            key = obj.initializing_id
            assert key is not None  # set for every object Norfair creates
            hist = self._histories.get(key)
            if hist is None:
                hist = deque(maxlen=self.config.history_length)
            x, y = obj.estimate[0]
            hist.append((t, float(x), float(y)))
            histories[key] = hist
        self._histories = histories
        return active

    def _track(self, obj: TrackedObject) -> Track:
        assert obj.id is not None and obj.initializing_id is not None  # confirmed
        x, y = obj.estimate[0]
        assert self._period is not None
        vx, vy = obj.estimate_velocity[0] / self._period
        history = np.array(self._histories[obj.initializing_id], dtype=np.float64)
        history.flags.writeable = False
        last_hit = obj.last_detection.age
        return Track(
            id=int(obj.id) + self._id_offset,
            position=(float(x), float(y)),
            velocity=(float(vx), float(vy)),
            age=int(obj.age),
            missed=int(obj.age - (last_hit if last_hit is not None else 0)),
            history=history,
        )


def _frame_time(t: Any) -> float:
    try:
        value = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"t must be a number of seconds, got {t!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"t must be finite, got {value!r}")
    return value


def _detection_points(detections: ArrayLike | None) -> FloatArray | None:
    """Validate detections to an ``(n, 2)`` float array, ``None`` for no detections."""
    if detections is None:
        return None
    try:
        # A copy: Norfair keeps references to the points it is given.
        a = np.array(detections, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            "detections must be an (n, 2) array or a sequence of (x, y) pairs of numbers"
        ) from None
    if a.shape in ((0,), (0, 2)):
        return None
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"detections must be (x, y) rows, an (n, 2) array; got shape {a.shape}")
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"detections row {i} is not finite: {a[i].tolist()}")
    return a
