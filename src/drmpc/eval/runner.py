"""Seeded evaluation episodes and the outcome summary (docs/contracts.md §JSON output)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.termination import REFERENCE_DISCOUNT, raise_incentive
from drmpc.obs.builder import Observation
from drmpc.rl.rolling import DEPART_TOLERANCE
from drmpc.sim.rewards import REWARD_TERMS

EVAL_SEED_OFFSET = 1_000_003
"""Evaluation seeds are ``EVAL_SEED_OFFSET + 1000 * seed + episode``; training seeds are
small integers used directly, so the two never overlap for seeds below 1000."""


STOPPED_SPEED = 0.1
"""A safety-human raise counts as the person's doing (``human_raise == "stopped"``) when the
robot's executed speed at the raising step is at most this (m/s) and the nearest person was
moving toward it. 0.1 lies between the two slowest backup speeds of the heuristic (ref: 0.05
and 0.15 m/s): a robot creeping at 0.05 m/s is stopped, one at 0.15 m/s is not."""


StepCallback = Callable[[Observation, float, Observation, bool, bool, dict[str, Any]], None]
"""``on_step(obs, reward, next_obs, terminated, truncated, info)`` of :func:`run_episode`."""


class Policy(Protocol):
    """What ``simulate`` and ``evaluate`` drive (docs/interfaces.md)."""

    name: str

    def reset(self) -> None:
        """Forget any internal state before a new episode."""

    def act(self, obs: Observation, env: PathCrowdEnv) -> np.ndarray:
        """The (v, w) to execute in state ``obs``."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluation episode.

    Attributes:
        scenario: scenario name.
        leg: index of the path within the scenario.
        seed: the episode's reset seed.
        outcome: one of :data:`~drmpc.env.crowd_env.OUTCOMES`.
        steps: steps taken.
        time: navigation time in seconds.
        path_length: arclength the episode had to cover, metres.
        nnt: navigation time / path length (s/m) when successful, else ``None``.
        deviation: mean distance to the path per step, metres.
        disturbance: summed disturbance penalty magnitude over the episode.
        reward: summed reward.
        min_human_distance: smallest robot-human edge distance seen, metres.
        collision: a human or corridor collision happened.
        min_time_to_collision: smallest constant-velocity time to contact with a human over
            the episode, seconds (``inf`` when never on a collision course).
        distance_travelled: metres the robot drove.
        path_irregularity: total absolute heading change per metre driven, rad/m.
        jerk: mean absolute linear jerk, m/s^3 (second difference of the executed speed).
        reward_terms: the episode's sum of each reward term (``reward`` is their total).
        human_raise: for an episode that ended in a safety-human raise, whose motion closed
            the gap: ``"stopped"`` (the robot at most :data:`STOPPED_SPEED` and the nearest
            person moving toward it: a replayed pedestrian walking into a robot that waits)
            or ``"moving"`` (every other raise: the robot faster than that, whichever way, or
            the person not closing in); ``None`` for any other outcome.
        departures: per band of the nearest person's edge distance during the step
            (:data:`DISTANCE_BANDS`), ``[steps whose executed action departed from a_MPC,
            steps]``: where a policy leaves the path tracker (MPC: never; a residual that is
            on where nobody is near costs progress for nothing).
        raise_incentive: per raise kind (``safety_human``, ``safety_corridor``), the steps at
            which ending the episode with that raise would have returned more, at the
            learner's discount, than carrying on as the policy did
            (:func:`drmpc.eval.termination.raise_incentive`).
    """

    scenario: str
    leg: int
    seed: int
    outcome: str
    steps: int
    time: float
    path_length: float
    nnt: float | None
    deviation: float
    disturbance: float
    reward: float
    min_human_distance: float
    collision: bool
    min_time_to_collision: float = float("inf")
    distance_travelled: float = 0.0
    path_irregularity: float = 0.0
    jerk: float = 0.0
    reward_terms: dict[str, float] = field(default_factory=dict)
    human_raise: str | None = None
    raise_incentive: dict[str, int] = field(default_factory=dict)
    departures: dict[str, list[int]] = field(default_factory=dict)


def raise_cause(env: PathCrowdEnv, robot_speed: float) -> str:
    """``"stopped"`` or ``"moving"``: who closed the gap at a safety-human raise just raised.

    ``"stopped"`` when ``robot_speed`` is at most :data:`STOPPED_SPEED` and the nearest
    active person's last velocity has a positive component toward the robot; else
    ``"moving"``. Reads the environment's state after the raising step.
    """
    hm = env.humans
    rel = env.pose[:2] - hm.positions[hm.active]
    if robot_speed > STOPPED_SPEED or rel.shape[0] == 0:
        return "moving"
    i = int(np.argmin(np.hypot(rel[:, 0], rel[:, 1])))
    toward = float(hm.velocities[hm.active][i] @ rel[i])
    return "stopped" if toward > 0.0 else "moving"


def run_episode(
    env: PathCrowdEnv,
    policy: Policy,
    seed: int,
    leg: int,
    on_frame: Callable[[np.ndarray], None] | None = None,
    on_step: StepCallback | None = None,
    discount: float = REFERENCE_DISCOUNT,
) -> EpisodeRecord:
    """Run one episode from a fresh reset and record its outcome.

    Args:
        env: the environment.
        policy: what acts.
        seed: the reset seed.
        leg: which of the scenario's paths.
        on_frame: receives every rendered frame.
        on_step: receives every step's ``(obs, reward, next_obs, terminated, truncated,
            info)`` (the executed action is ``info["executed_action"]``).
        discount: the learner's discount, for :attr:`EpisodeRecord.raise_incentive`.
    """
    obs, _ = env.reset(seed=seed, options={"leg": leg})
    policy.reset()
    path_length = env.episode_path_length
    _send_frame(env, on_frame)
    tally = _EpisodeTally(env)
    info: dict[str, Any] = {}
    while True:
        action = policy.act(obs, env)
        tally.min_ttc = min(tally.min_ttc, time_to_collision(env, tally.contact))
        prev = obs
        obs, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(prev, float(reward), obs, bool(terminated), bool(truncated), info)
        tally.add(env.pose, prev, reward, info)
        _send_frame(env, on_frame)
        if terminated or truncated:
            break
    return _episode_record(env, seed, leg, path_length, info, tally, discount)


def _send_frame(env: PathCrowdEnv, on_frame: Callable[[np.ndarray], None] | None) -> None:
    """Hand ``env``'s rendered frame to ``on_frame`` (rendering only when there is one)."""
    if on_frame is not None:
        frame = env.render()
        if frame is not None:
            on_frame(frame)


class _EpisodeTally:
    """What :func:`run_episode` accumulates step by step, from the state after the reset."""

    def __init__(self, env: PathCrowdEnv) -> None:
        self.total_dev = self.total_dist = self.total_reward = 0.0
        self.min_d = self.min_ttc = float("inf")
        self.collision = False
        self.poses = [env.pose]
        self.speeds: list[float] = []
        self.terms = dict.fromkeys(REWARD_TERMS, 0.0)
        self.rewards: list[float] = []
        self.departures = {band: [0, 0] for band in DISTANCE_BANDS}
        self.contact = env.config.robot.radius + env.config.crowd.radius

    def add(self, pose: Any, prev: Observation, reward: Any, info: dict[str, Any]) -> None:
        """Count one step: the pose reached, from observation ``prev``, with its reward and info."""
        self.poses.append(pose)
        self.speeds.append(float(info["executed_action"][0]))
        self.total_reward += reward
        self.rewards.append(float(reward))
        tally = self.departures[distance_band(float(info["min_human_distance"]))]
        tally[1] += 1
        a_mpc = np.asarray(prev["mpc_actions"][0], dtype=np.float64)
        tally[0] += int(
            np.abs(np.asarray(info["executed_action"]) - a_mpc).max() > DEPART_TOLERANCE
        )
        for k in self.terms:
            self.terms[k] += float(info[f"reward/{k}"])
        self.total_dev += info["deviation"]
        self.total_dist += -info["reward/disturbance"]
        self.min_d = min(self.min_d, info["min_human_distance"])
        self.collision |= bool(info["collision_human"] or info["collision_corridor"])


def _episode_record(
    env: PathCrowdEnv,
    seed: int,
    leg: int,
    path_length: float,
    info: dict[str, Any],
    tally: _EpisodeTally,
    discount: float,
) -> EpisodeRecord:
    """The record of an episode that ended with ``info``, from its ``tally``."""
    steps = int(info["episode_steps"])
    dt = env.config.robot.dt
    time = steps * dt
    outcome = str(info["outcome"])
    cause = raise_cause(env, tally.speeds[-1]) if outcome == "safety_human" else None
    p = np.array(tally.poses)
    travelled = float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum())
    turning = float(np.abs((np.diff(p[:, 2]) + np.pi) % (2 * np.pi) - np.pi).sum())
    v = np.array(tally.speeds)
    jerk = float(np.abs(np.diff(v, n=2)).mean() / dt**2) if v.size > 2 else 0.0
    return EpisodeRecord(
        scenario=env.spec_scenario.name,
        leg=leg,
        seed=seed,
        outcome=outcome,
        steps=steps,
        time=time,
        path_length=path_length,
        nnt=time / path_length if outcome == "success" else None,
        deviation=tally.total_dev / max(steps, 1),
        disturbance=tally.total_dist,
        reward=tally.total_reward,
        min_human_distance=tally.min_d,
        collision=tally.collision,
        min_time_to_collision=tally.min_ttc,
        distance_travelled=travelled,
        path_irregularity=turning / travelled if travelled > 1e-6 else 0.0,
        jerk=jerk,
        reward_terms=tally.terms,
        human_raise=cause,
        raise_incentive=raise_incentive(tally.rewards, raise_penalties(env), discount),
        departures=tally.departures,
    )


DISTANCE_BANDS = ("<1 m", "1-2 m", "2-4 m", ">=4 m")
"""Bands of the nearest person's edge distance that :attr:`EpisodeRecord.departures` uses."""


def distance_band(distance: float) -> str:
    """The :data:`DISTANCE_BANDS` label of an edge distance in metres."""
    for edge, band in zip((1.0, 2.0, 4.0), DISTANCE_BANDS, strict=False):
        if distance < edge:
            return band
    return DISTANCE_BANDS[-1]


RAISE_KINDS = ("safety_human", "safety_corridor")
"""The terminal raises whose penalty :attr:`EpisodeRecord.raise_incentive` compares against."""


def raise_penalties(env: PathCrowdEnv) -> dict[str, float]:
    """The terminal penalty of each raise kind under the environment's reward."""
    r = env.config.reward
    return {"safety_human": r.human_collision, "safety_corridor": r.corridor_collision}


def time_to_collision(env: PathCrowdEnv, contact: float) -> float:
    """Constant-velocity time until the robot touches any active human (``inf`` if never).

    Both keep their current velocities (the robot along its heading); contact is a centre
    distance of ``contact`` (the sum of the radii). Already touching gives 0.
    """
    hm = env.humans
    x, y, th = env.pose
    v = env.velocity[0]
    rel = hm.positions[hm.active] - np.array([x, y])
    vel = hm.velocities[hm.active] - v * np.array([np.cos(th), np.sin(th)])
    if rel.shape[0] == 0:
        return float("inf")
    # |rel + vel t| = contact: a t^2 + b t + c = 0 with the smallest non-negative root.
    a = np.sum(vel * vel, axis=1)
    b = 2.0 * np.sum(rel * vel, axis=1)
    c = np.sum(rel * rel, axis=1) - contact**2
    if np.any(c <= 0.0):
        return 0.0
    disc = b * b - 4.0 * a * c
    ok = (a > 1e-12) & (disc >= 0.0) & (b < 0.0)
    if not np.any(ok):
        return float("inf")
    t = (-b[ok] - np.sqrt(disc[ok])) / (2.0 * a[ok])
    return float(t.min())


def evaluation_seeds(seed: int, episodes: int) -> list[int]:
    """The reset seeds of ``episodes`` evaluation episodes for base ``seed``."""
    return [EVAL_SEED_OFFSET + 1000 * seed + i for i in range(episodes)]


def run_episodes(
    env: PathCrowdEnv,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    on_frame: Callable[[np.ndarray], None] | None = None,
    progress: Callable[[EpisodeRecord], None] | None = None,
    on_step: StepCallback | None = None,
) -> list[EpisodeRecord]:
    """Run ``episodes`` seeded episodes, cycling through the scenario's paths."""
    records = []
    for i, s in enumerate(evaluation_seeds(seed, episodes)):
        rec = run_episode(
            env, policy, s, leg=i % len(env.paths), on_frame=on_frame, on_step=on_step
        )
        records.append(rec)
        if progress is not None:
            progress(rec)
    return records


def summarise(records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """Outcome rates, NNT, disturbance, deviation and return (docs/contracts.md §JSON output).

    The rates of the five outcomes (and ``timeout``, present only when an episode was
    truncated) sum to 1. ``nnt`` is ``None`` when no episode succeeded. ``shrr_stopped`` and
    ``shrr_moving`` split ``shrr`` by :attr:`EpisodeRecord.human_raise` (they sum to it).
    """
    n = len(records)
    out: dict[str, Any] = {"episodes": n}
    keys = {
        "success": "sr",
        "end_deviation": "edr",
        "safety_human": "shrr",
        "safety_corridor": "scrr",
        "actuation": "atr",
    }
    for outcome, key in keys.items():
        out[key] = sum(r.outcome == outcome for r in records) / n if n else 0.0
    for cause in ("stopped", "moving"):
        hits = sum(r.outcome == "safety_human" and r.human_raise == cause for r in records)
        out[f"shrr_{cause}"] = hits / n if n else 0.0
    timeouts = sum(r.outcome == "timeout" for r in records)
    if timeouts:
        out["timeout"] = timeouts / n
    nnts = [r.nnt for r in records if r.nnt is not None]
    out["nnt"] = float(np.mean(nnts)) if nnts else None
    out["disturbance"] = float(np.mean([r.disturbance for r in records])) if n else 0.0
    out["deviation"] = float(np.mean([r.deviation for r in records])) if n else 0.0
    # The objective itself: the return under the environment's reward (the paper's by default).
    steps = sum(r.steps for r in records)
    out["return"] = float(np.mean([r.reward for r in records])) if n else 0.0
    out["return_per_step"] = float(sum(r.reward for r in records) / steps) if steps else 0.0
    out["raise_incentive"] = {
        k: float(sum(r.raise_incentive.get(k, 0) for r in records) / steps) if steps else 0.0
        for k in RAISE_KINDS
    }
    out["departs_from_mpc"] = _departure_shares(records)
    out["return_terms"] = {
        k: float(np.mean([r.reward_terms.get(k, 0.0) for r in records])) if n else 0.0
        for k in REWARD_TERMS
    }
    if n:
        # Social-navigation metrics after Francis et al. 2023 (means over episodes).
        ttc = np.array([r.min_time_to_collision for r in records])
        out["social"] = {
            "min_human_distance": float(np.mean([min(r.min_human_distance, 1e3) for r in records])),
            "min_time_to_collision": float(np.median(ttc)) if np.isfinite(ttc).any() else None,
            "distance_travelled": float(np.mean([r.distance_travelled for r in records])),
            "path_irregularity": float(np.mean([r.path_irregularity for r in records])),
            "jerk": float(np.mean([r.jerk for r in records])),
        }
    return out


def summarise_by_scenario(records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """:func:`summarise` overall plus ``per_scenario`` (the JSON object of docs/contracts.md)."""
    out = summarise(records)
    names = list(dict.fromkeys(r.scenario for r in records))
    out["per_scenario"] = {
        name: summarise([r for r in records if r.scenario == name]) for name in names
    }
    return out


def _departure_shares(records: Sequence[EpisodeRecord]) -> dict[str, float | None]:
    """Share of steps departing from a_MPC, over all steps and per distance band."""
    dep = {b: sum(r.departures.get(b, [0, 0])[0] for r in records) for b in DISTANCE_BANDS}
    steps = {b: sum(r.departures.get(b, [0, 0])[1] for r in records) for b in DISTANCE_BANDS}
    total = sum(steps.values())
    out: dict[str, float | None] = {"all": sum(dep.values()) / total if total else None}
    out.update({b: dep[b] / steps[b] if steps[b] else None for b in DISTANCE_BANDS})
    return out


def records_to_dicts(records: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
    """Plain dicts, for JSON or CSV output."""
    return [asdict(r) for r in records]


SUMMARY_KEYS = (
    "sr",
    "edr",
    "shrr",
    "shrr_stopped",
    "shrr_moving",
    "scrr",
    "atr",
    "nnt",
    "disturbance",
    "deviation",
    "return",
    "return_per_step",
)


def mean_ci95(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and 95% confidence half-width (Student's t, ``n - 1`` degrees of freedom).

    Returns:
        ``(None, None)`` without values; the half-width is ``None`` for a single value.
    """
    vals = np.asarray(values, dtype=np.float64)
    if vals.size == 0:
        return None, None
    if vals.size == 1:
        return float(vals[0]), None
    from scipy import stats

    half = stats.t.ppf(0.975, vals.size - 1) * vals.std(ddof=1) / np.sqrt(vals.size)
    return float(vals.mean()), float(half)


def aggregate(summaries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Mean and 95% confidence half-widths across several policies (e.g. training seeds).

    The half-width is Student's t at 97.5% with ``n - 1`` degrees of freedom times the
    standard error over the ``n`` policies (``None`` with a single policy).

    Returns:
        the keys of docs/contracts.md §JSON output holding the means (``episodes`` is the
        total), plus ``ci95`` with the half-widths and ``policies`` with each policy's own
        summary.
    """
    n = len(summaries)
    out: dict[str, Any] = {"episodes": sum(s["episodes"] for s in summaries.values())}
    ci: dict[str, float | None] = {}
    for key in SUMMARY_KEYS:
        out[key], ci[key] = mean_ci95(
            [s[key] for s in summaries.values() if s.get(key) is not None]
        )
    out["ci95"] = ci
    out["policies"] = dict(summaries)
    out["n_policies"] = n
    return out


PAIRED_KEYS = ("return", "success", "safety_human", "disturbance", "progress_rate")
"""Per-episode quantities :func:`paired_difference` compares."""


def _episode_values(r: EpisodeRecord) -> dict[str, float]:
    return {
        "return": r.reward,
        "success": float(r.outcome == "success"),
        "safety_human": float(r.outcome == "safety_human"),
        "disturbance": r.disturbance,
        # Path advancement per step (the term the learned policies were seen to give up).
        "progress_rate": r.reward_terms.get("path_advancement", 0.0) / max(r.steps, 1),
    }


def paired_difference(
    records: Sequence[EpisodeRecord], baseline: Sequence[EpisodeRecord]
) -> dict[str, Any]:
    """Episode-by-episode differences ``records - baseline`` on the same evaluation episodes.

    Both lists must come from the same scenarios, seeds and legs (the same ``evaluate``
    call), so each difference compares two policies in one situation and the crowd's variance
    cancels. Returns, for each of :data:`PAIRED_KEYS`, the mean difference, its 95% interval
    half-width (Student's t over episodes) and the share of episodes where the policy did
    better (``wins``: higher, or lower for ``safety_human`` and ``disturbance``).

    Raises:
        ValueError: the two lists are not the same episodes.
    """
    if [(r.scenario, r.seed, r.leg) for r in records] != [
        (b.scenario, b.seed, b.leg) for b in baseline
    ]:
        raise ValueError("paired comparison needs the same episodes for both policies")
    out: dict[str, Any] = {"episodes": len(records)}
    lower_is_better = ("safety_human", "disturbance")
    for key in PAIRED_KEYS:
        d = np.array([_episode_values(a)[key] - _episode_values(b)[key]
                      for a, b in zip(records, baseline, strict=True)])  # fmt: skip
        mean, half = mean_ci95(d.tolist())
        better = d < 0 if key in lower_is_better else d > 0
        out[key] = {
            "diff": mean,
            "ci95": half,
            "wins": float(better.mean()) if d.size else None,
            "ties": float((d == 0).mean()) if d.size else None,
        }
    return out
