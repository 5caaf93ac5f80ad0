"""People tracking from per-frame detections: identities, occlusions, false detections."""

import numpy as np
import pytest

from drmpc.runtime import Controller
from drmpc.runtime.tracking import PeopleTracker, Track, TrackerConfig

DT = 0.1  # the frame period of most tests (a 10 Hz LiDAR)


def walk(start, velocity, k, dt=DT):
    """Position at frame k of a person walking at constant velocity (m/s)."""
    return np.asarray(start, dtype=float) + np.asarray(velocity, dtype=float) * dt * k


def nearest(truth, track):
    """Index of the true person closest to the track."""
    return int(np.argmin(np.linalg.norm(np.asarray(truth) - track.position, axis=1)))


def by_id(tracks):
    return {t.id: t for t in tracks}


def test_crossing_people_keep_their_ids():
    # Diagonal paths through the same point at the same time, with detection noise.
    frames = 60

    def truth(k):
        s = k / (frames - 1)
        return np.array([[-3 + 6 * s, -3 + 6 * s], [-3 + 6 * s, 3 - 6 * s]])

    for seed in range(5):
        rng = np.random.default_rng(seed)
        tracker = PeopleTracker()
        owner = None
        for k in range(frames):
            tracks = tracker.update(k * DT, truth(k) + rng.normal(0.0, 0.1, (2, 2)))
            if k < 2:
                assert tracks == []  # not confirmed yet (min_hits = 3)
                continue
            assert len(tracks) == 2 and all(t.missed == 0 for t in tracks), (seed, k)
            if np.ptp(truth(k)[:, 1]) < 0.5:
                continue  # at the crossing "nearest person" says nothing
            now = {t.id: nearest(truth(k), t) for t in tracks}
            owner = owner or now
            assert now == owner, (seed, k)
        assert sorted(owner) == [1, 2]


def test_occluded_person_keeps_id_and_is_predicted():
    tracker = PeopleTracker()
    v = (1.2, 0.0)
    other = np.array([0.0, 3.0])  # someone standing still meanwhile
    occluded = range(20, 26)  # six frames, within max_missed_frames = 10
    ids = set()
    for k in range(40):
        dets = [other] if k in occluded else [walk((-2, 0), v, k), other]
        tracks = by_id(tracker.update(k * DT, dets))
        if k < 2:
            continue
        walker = min(tracks.values(), key=lambda t: abs(t.position[1]))
        ids.add(walker.id)
        if k in occluded:
            assert walker.missed == k - occluded.start + 1
            # Coasting at the estimated velocity: close to where the person really is.
            assert np.linalg.norm(np.subtract(walker.position, walk((-2, 0), v, k))) < 0.1
        else:
            assert walker.missed == 0
    assert len(ids) == 1
    assert np.allclose(walker.velocity, v, atol=0.05)


def test_single_false_detection_is_never_confirmed():
    tracker = PeopleTracker()
    person_ids = set()
    for k in range(30):
        dets = [walk((0, 0), (1.0, 0.0), k)]
        if k == 10:
            dets.append([5.0, 5.0])  # a false positive, far from anyone
        if k == 20:
            dets.append(walk((0, 0), (1.0, 0.0), k) + [0.0, 0.6])  # one beside the person
        tracks = tracker.update(k * DT, dets)
        assert len(tracks) == (1 if k >= 2 else 0), k
        person_ids |= {t.id for t in tracks}
        assert np.allclose(tracker.as_controller_people()[:, 2], 0.0, atol=0.05)
    assert person_ids == {1}


def test_false_detection_is_reported_when_one_hit_confirms():
    # The same false positive with min_hits = 1: what min_hits is there to prevent.
    tracker = PeopleTracker(TrackerConfig(min_hits=1, frame_period=DT))
    assert len(tracker.update(0.0, [[5.0, 5.0]])) == 1


def test_person_who_leaves_is_dropped_after_the_miss_limit():
    config = TrackerConfig(max_missed_frames=4)
    tracker = PeopleTracker(config)
    for k in range(10):
        tracker.update(k * DT, [walk((0, 0), (1.0, 0.5), k)])
    (gone,) = tracker.tracks
    for m in range(1, config.max_missed_frames + 1):
        (track,) = tracker.update((9 + m) * DT, None)
        assert track.id == gone.id and track.missed == m
    assert tracker.update((10 + config.max_missed_frames) * DT, np.zeros((0, 2))) == []
    assert tracker.as_controller_people().shape == (0, 3)
    # Coming back later is a new person.
    tracker.update(2.0, [[0.0, 0.0]])
    tracker.update(2.1, [[0.0, 0.0]])
    (new,) = tracker.update(2.2, [[0.0, 0.0]])
    assert new.id != gone.id


def test_parallel_walkers_with_noise_keep_their_ids():
    for seed in range(10):
        rng = np.random.default_rng(seed)
        tracker = PeopleTracker()
        lanes = None
        for k in range(80):
            truth = np.array([walk((-4, 0.0), (1.2, 0), k), walk((-4, 1.5), (1.2, 0), k)])
            tracks = tracker.update(k * DT, truth + rng.normal(0.0, 0.1, (2, 2)))
            if k < 2:
                continue
            now = {t.id: t.position[1] > 0.75 for t in tracks}
            lanes = lanes or now
            assert now == lanes, (seed, k)
        assert len(lanes) == 2


def test_dropped_frames_count_as_misses():
    tracker = PeopleTracker()
    for k in range(5):
        tracker.update(k * DT, [[0.0, 0.0]])
    (track,) = tracker.update(0.4 + 3 * DT, None)  # three periods later: three misses
    assert track.missed == 3
    (track,) = tracker.update(0.75, [[0.0, 0.0]])  # 0.05 s later: one frame
    assert track.missed == 0 and track.age == 8
    assert tracker.update(100.0, None) == []  # a long gap outlives every track


def test_track_fields_and_history():
    config = TrackerConfig(history_length=5)
    tracker = PeopleTracker(config)
    for k in range(3):
        tracks = tracker.update(1.0 + k * DT, [[k * 0.1, 2.0]])
    (track,) = tracks
    assert isinstance(track, Track) and track.id == 1 and track.age == 2 and track.missed == 0
    # The history starts at the first detection, before confirmation.
    assert track.history.shape == (3, 3)
    assert np.allclose(track.history[:, 0], [1.0, 1.1, 1.2])
    assert np.allclose(track.history[0, 1:], [0.0, 2.0])
    assert tuple(track.history[-1, 1:]) == track.position
    with pytest.raises(ValueError, match="read-only"):
        track.history[0, 0] = 0.0
    for k in range(3, 10):
        (track,) = tracker.update(1.0 + k * DT, [[k * 0.1, 2.0]])
    assert track.history.shape == (5, 3)
    assert np.allclose(track.history[:, 0], 1.0 + np.arange(5, 10) * DT)
    assert np.allclose(track.velocity, (1.0, 0.0), atol=0.1)
    rows = tracker.as_controller_people()
    assert rows.shape == (1, 3) and tuple(rows[0]) == (1.0, *track.position)


def test_reset_never_reuses_ids():
    tracker = PeopleTracker(TrackerConfig(min_hits=1, frame_period=DT))
    (a,) = tracker.update(5.0, [[0.0, 0.0]])
    tracker.reset()
    assert tracker.time is None and tracker.tracks == []
    (b,) = tracker.update(0.0, [[0.0, 0.0]])  # a new timeline may start earlier
    assert b.id > a.id


@pytest.mark.parametrize(
    ("detections", "message"),
    [
        ([1.0, 2.0], r"\(n, 2\) array; got shape \(2,\)"),
        ([[1.0, 2.0, 3.0]], r"got shape \(1, 3\)"),
        (np.zeros((0, 3)), r"got shape \(0, 3\)"),
        ([[0.0, 0.0], [np.nan, 1.0]], r"detections row 1 is not finite: \[nan, 1.0\]"),
        ([[np.inf, 0.0]], "row 0 is not finite"),
        ([["a", 0.0]], "must be an"),
    ],
)
def test_bad_detections_raise_and_change_nothing(detections, message):
    tracker = PeopleTracker(TrackerConfig(min_hits=1))
    tracker.update(0.0, [[0.0, 0.0]])
    before = tracker.tracks
    with pytest.raises(ValueError, match=message):
        tracker.update(0.1, detections)
    assert tracker.time == 0.0 and tracker.tracks == before
    assert tracker.update(0.1, [[0.0, 0.0]])[0].age == 1


def test_time_must_increase():
    tracker = PeopleTracker()
    tracker.update(1.0, None)
    with pytest.raises(ValueError, match="not after the previous frame"):
        tracker.update(0.9, None)
    with pytest.raises(ValueError, match="not after the previous frame"):
        tracker.update(1.0, None)
    with pytest.raises(ValueError, match="t must be finite"):
        tracker.update(float("nan"), None)
    with pytest.raises(ValueError, match="t must be a number"):
        tracker.update(None, None)  # type: ignore[arg-type]
    assert tracker.time == 1.0


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("gating_distance", 0.0, "positive number"),
        ("frame_period", float("nan"), "positive number"),
        ("max_missed_frames", 0, "at least 1"),
        ("min_hits", 2.5, "integer"),
        ("min_hits", 11, "at most max_missed_frames"),
    ],
)
def test_bad_config(field, value, message):
    with pytest.raises(ValueError, match=f"TrackerConfig.{field}.*{message}"):
        TrackerConfig(**{field: value})


def test_tracks_feed_the_controller():
    tracker = PeopleTracker()
    ctrl = Controller("mpc", [[0.0, 0.0], [10.0, 0.0]])
    for k in range(10):
        tracker.update(k * DT, [walk((3, 1), (0, -0.5), k), walk((5, -1), (0, 0.5), k)])
    cmd = ctrl.tick(1.0, (0.0, 0.0, 0.0), (0.0, 0.0), tracker.as_controller_people())
    assert sorted(ctrl.tracked_people) == [t.id for t in tracker.tracks] == [1, 2]
    assert cmd.people_in_state == 2


@pytest.mark.parametrize("hz", [4.0, 10.0])
def test_frame_period_comes_from_the_timestamps(hz):
    # The controller's 4 Hz: with the old fixed 0.1 s period every call looked like a dropped
    # frame plus a hit, and no track was ever confirmed.
    dt = 1.0 / hz
    tracker = PeopleTracker()
    assert tracker.frame_period is None
    confirmed_at = None
    for k in range(8):
        tracks = tracker.update(k * dt, [walk((0, 0), (1.0, 0.0), k, dt)])
        if tracks and confirmed_at is None:
            confirmed_at = k
    assert tracker.frame_period == pytest.approx(dt)
    assert confirmed_at == TrackerConfig().min_hits - 1
    (track,) = tracker.tracks
    assert track.velocity[0] == pytest.approx(1.0, abs=0.15) and track.missed == 0
    assert PeopleTracker(TrackerConfig(frame_period=0.1)).frame_period == 0.1
    with pytest.raises(ValueError, match="frame_period"):
        TrackerConfig(frame_period=0.0)
