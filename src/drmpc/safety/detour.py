"""The heuristic's ``commit`` rule: a detour around people who stand on the path.

The paper (Section VI-C) says that when the robot approaches a static human, "OOD detection
is triggered, and the heuristic policy guides the robot around the human". The paper's rule,
the CVMM-safe backup action closest to a_MPC (``rule="nearest"``), picks afresh at every step
and never commits to a side: in front of a person standing on the path it turns one way,
then the other, and creeps into the person (SR 0.00 on ``examples/scenarios/line-up-static``).

The ``commit`` rule adds a plan on top of the same CVMM check. From the observation alone
(``docs/interfaces.md``: the local path and the people's histories in the robot frame):

1. **Blockers**: people seen at least twice and slower than
   :attr:`DetourConfig.standing_speed` whose position lies
   within the passing clearance of the path centreline, from :attr:`DetourConfig.behind`
   behind the robot to :attr:`DetourConfig.lookahead` ahead of it (along the path). The
   nearest blocker and those within two clearances after it form the *group* to pass.
2. **Side**: passing left needs a lateral offset of the group's leftmost person plus the
   clearance, passing right the rightmost minus it; a side is feasible when that offset
   stays :attr:`DetourConfig.corridor_margin` inside the safety-corridor raise line. Among the
   feasible sides the one nearer the robot's own lateral offset wins (ties: more room, then
   right, the backup set's tie-break). Once chosen the side is kept while any person it was
   kept for is still in the group (hysteresis): only when the other side is feasible and
   cheaper by :attr:`DetourConfig.hysteresis` metres of lateral travel, or the committed side
   lacks more than that much room, does it change.
3. **Detour action**: pure pursuit of the path shifted sideways by the required offset over
   the group (full offset from :attr:`DetourConfig.approach` before the first person to as
   far after the last, ramping to zero over :attr:`DetourConfig.ramp` on both sides), at
   :attr:`DetourConfig.speed`.

The heuristic then executes the detour action when it is CVMM-safe, and otherwise the
CVMM-safe backup closest to it, so the check's guarantee against moving people is the
``nearest`` rule's. Where nothing blocks the path the rule is exactly ``nearest``. Once the
group is :attr:`DetourConfig.behind` behind the robot the plan ends and the MPC brings the
robot back to the path. Nothing here imports torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

RULES: tuple[str, ...] = ("nearest", "commit")
"""Heuristic rules: ``nearest`` (paper Section V: the CVMM-safe backup closest to a_MPC,
every step afresh; Table I's runs used it) and ``commit`` (this module)."""

# A standing person's clearance beyond this many clearances after the group's first person
# belongs to the next group (the robot cannot return to the path between them anyway).
_GROUP_SPAN = 2.0


@dataclass(frozen=True)
class DetourConfig:
    """Parameters of the ``commit`` rule (none is in the paper, which gives no rule).

    Attributes:
        standing_speed: people slower than this (m/s, from their last two observed
            positions, as the CVMM estimates it; a person seen only once is not judged yet)
            can block the path (0.1: on line-up-static, 50 episodes, 0.3 and
            0.2 gave SR 0.82 and 0.86, 0.1 gave 0.94: ORCA walkers slowed to 0.15-0.3 m/s by
            the standing people held the detour out too long).
        lookahead: blockers are looked for up to this far ahead along the path, metres
            (4.0: the path state's 20 nodes at 0.2 m, ref).
        behind: a group stays the one being passed until it is this far behind the robot
            along the path, metres (0.6: two robot radii, ref 0.3 m).
        pass_margin: lateral clearance beyond the safety-human raise distance, metres: the
            robot passes a person at ``robot_radius + human_radius + human_raise_distance +
            pass_margin`` (0.15, with ``corridor_margin``: 0.97 m for the paper's radii,
            which leaves 0.28 m of room on each side of a person on the centreline).
        corridor_margin: the detour's offset stays this far inside the safety-corridor raise
            line, metres (0.15: half a robot radius, ref 0.3 m; 1.25 m in the paper's
            corridor).
        hysteresis: the other side must be cheaper by this much lateral travel, metres, to
            switch sides for the same group (0.3: one robot radius, ref 0.3 m).
        approach: the full offset holds from this far before the group's first person to as
            far after its last, metres along the path (1.0).
        ramp: the offset ramps from zero over this length before and after that, metres
            (1.5: a slope of about 0.65 for a 0.97 m offset, within the turn the robot makes
            at ``speed`` with the paper's 1 rad/s).
        pursuit_distance: pure-pursuit look-ahead along the path, metres (1.0).
        speed: detour speed, m/s (0.6: the fastest backup action, ref).
        same_group: a group holding a person within this distance (metres, laterally, and
            no farther ahead) of the one the side was kept for at the last step is the same
            group, so its side is kept (0.3: one robot radius, ref 0.3 m).
    """

    standing_speed: float = 0.1
    lookahead: float = 4.0
    behind: float = 0.6
    pass_margin: float = 0.15
    corridor_margin: float = 0.15
    hysteresis: float = 0.3
    approach: float = 1.0
    ramp: float = 1.5
    pursuit_distance: float = 1.0
    speed: float = 0.6
    same_group: float = 0.3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            positive = f.name in ("lookahead", "ramp", "pursuit_distance", "speed")
            ok = math.isfinite(value) and (value > 0 if positive else value >= 0)
            if not ok:
                bound = "> 0" if positive else ">= 0"
                raise ValueError(
                    f"heuristic.detour.{f.name} must be a finite number {bound}, got {value!r}"
                )


@dataclass(frozen=True)
class HeuristicOptions:
    """Which heuristic rule the safety pipeline and the ``heuristic`` policy use.

    Attributes:
        rule: ``commit`` (default: a side-committed detour around people standing on the
            path, :mod:`drmpc.safety.detour`; measured with ``drmpc evaluate --policy
            heuristic``, it took the heuristic from SR 0.00 to 0.98-1.00 on the stress set's
            standing-people scenarios, 50 episodes each, and kept SR 1.00 / SHRR 0.00 on
            ``paper`` over 200 episodes, as ``nearest``; ``results/stress`` has the table)
            or ``nearest`` (paper Section V: the CVMM-safe backup closest to a_MPC, every
            step afresh; runs saved before this option existed were trained with it, and
            read back so; ``--env.heuristic.rule nearest`` reproduces them).
        detour: the ``commit`` rule's parameters.
    """

    LEGACY: ClassVar[dict[str, Any]] = {"rule": "nearest"}
    """What configs saved before a field existed ran with, where the default has changed
    (read by :func:`drmpc.core.config_io.from_dict` with ``saved=True``)."""

    rule: str = "commit"
    detour: DetourConfig = field(default_factory=DetourConfig)

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"heuristic.rule must be one of {', '.join(RULES)}, got {self.rule!r}")


@dataclass
class DetourMemory:
    """What the ``commit`` rule remembers between steps: the side taken for a group.

    Attributes:
        side: ``+1`` left, ``-1`` right, ``0`` no group being passed.
        lateral: lateral offset from the path of the person the side was kept for, metres.
        ahead: that person's arclength ahead of the robot at the last step, metres.
    """

    side: int = 0
    lateral: float = 0.0
    ahead: float = 0.0

    def clear(self) -> None:
        """Forget the group (nothing blocks the path, or a new episode)."""
        self.side, self.lateral, self.ahead = 0, 0.0, 0.0


@dataclass(frozen=True)
class DetourPlan:
    """The ``commit`` rule's decision in one state.

    Attributes:
        side: ``+1`` pass on the left, ``-1`` on the right.
        offset: the lateral offset from the path the group needs, metres (signed, clipped to
            the corridor's limit when no side is feasible).
        feasible: some side passes the group inside the corridor.
        action: ``(2,)`` the pure-pursuit ``(v, w)`` of the shifted path.
        blockers: people in the group.
        lateral: the robot's signed lateral offset from the path now, metres.
    """

    side: int
    offset: float
    feasible: bool
    action: FloatArray
    blockers: int
    lateral: float


@dataclass(frozen=True)
class _Polyline:
    start: FloatArray  # (S, 2) segment starts
    delta: FloatArray  # (S, 2) segment vectors
    length: FloatArray  # (S,)
    offset: FloatArray  # (S,) arclength at each segment start


def _polyline(nodes: FloatArray) -> _Polyline | None:
    """Non-degenerate segments of the observed path (clamped end nodes repeat)."""
    delta = np.diff(nodes, axis=0)
    length = np.hypot(delta[:, 0], delta[:, 1])
    keep = length > 1e-9
    if not keep.any():
        return None
    start, delta, length = nodes[:-1][keep], delta[keep], length[keep]
    offset = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    return _Polyline(start, delta, length, offset)


def project(points: FloatArray, line: _Polyline) -> tuple[FloatArray, FloatArray]:
    """Arclength along the polyline and signed lateral offset (+ left) of ``(P, 2)`` points."""
    ap = points[:, None, :] - line.start[None]  # (P, S, 2)
    u = np.einsum("psi,si->ps", ap, line.delta) / (line.length**2)
    u = np.clip(u, 0.0, 1.0)
    off = ap - u[..., None] * line.delta[None]
    d2 = np.einsum("psi,psi->ps", off, off)
    k = np.argmin(d2, axis=1)
    rows = np.arange(points.shape[0])
    s = line.offset[k] + u[rows, k] * line.length[k]
    cross = line.delta[k, 0] * ap[rows, k, 1] - line.delta[k, 1] * ap[rows, k, 0]
    lateral = np.where(cross >= 0.0, 1.0, -1.0) * np.sqrt(d2[rows, k])
    return s, lateral


def _point_at(line: _Polyline, s: float, lateral: float) -> FloatArray:
    """The point ``lateral`` metres left of the polyline at arclength ``s`` (extrapolated)."""
    k = int(np.clip(np.searchsorted(line.offset, s, side="right") - 1, 0, line.length.size - 1))
    t = (s - line.offset[k]) / line.length[k]
    if k > 0:
        t = max(t, 0.0)
    tangent = line.delta[k] / line.length[k]
    normal = np.array([-tangent[1], tangent[0]])
    return np.asarray(line.start[k] + t * line.delta[k] + lateral * normal, dtype=np.float64)


def _profile(s: float, first: float, last: float, offset: float, cfg: DetourConfig) -> float:
    """Lateral offset of the shifted path at arclength ``s`` (full over the group)."""
    lo, hi = first - cfg.approach, last + cfg.approach
    if s < lo:
        return offset * max(0.0, 1.0 - (lo - s) / cfg.ramp)
    if s > hi:
        return offset * max(0.0, 1.0 - (s - hi) / cfg.ramp)
    return offset


def observed_speeds(obs: dict[str, np.ndarray], dt: float) -> tuple[FloatArray, FloatArray]:
    """Current positions ``(M, 2)`` and speeds ``(M,)`` of the people seen at least twice.

    Speeds come from the last two observed positions, as the CVMM check's velocities. A
    person seen once is left out: nothing says yet whether they stand (every person is new
    at an episode's first step).
    """
    h = np.asarray(obs["humans"], dtype=np.float64)
    n = np.asarray(obs["human_lengths"], dtype=np.int64)
    seen = n >= 2
    h, n = h[seen], n[seen]
    rows = np.arange(h.shape[0])
    current = h[rows, n - 1]
    before = h[rows, n - 2]
    speed = np.hypot(current[:, 0] - before[:, 0], current[:, 1] - before[:, 1]) / dt
    return current, np.asarray(speed, dtype=np.float64)


def plan_detour(
    obs: dict[str, np.ndarray],
    memory: DetourMemory,
    cfg: DetourConfig,
    clearance: float,
    limit: float,
    w_max: float,
    dt: float,
) -> DetourPlan | None:
    """The detour around the people standing on the path ahead, or ``None`` if none does.

    Updates ``memory`` (the side kept for the group; cleared when nothing blocks).

    Args:
        obs: one observation (robot frame).
        memory: the side taken at earlier steps.
        cfg: the rule's parameters.
        clearance: centre distance to pass a person at, metres (the CVMM's human threshold
            plus ``cfg.pass_margin``).
        limit: the largest lateral offset a detour may take, metres (the safety-corridor
            raise line less ``cfg.corridor_margin``).
        w_max: the robot's largest turn rate, rad/s.
        dt: the observation's step, seconds.
    """
    line = _polyline(np.asarray(obs["path"], dtype=np.float64)[:, :2])
    found = _standing_ahead(obs, line, cfg, clearance, dt) if line is not None else None
    if line is None or found is None:
        memory.clear()
        return None
    s_robot, e_robot, ahead, l_h = found
    first = int(np.argmin(ahead))
    group = ahead <= ahead[first] + _GROUP_SPAN * clearance
    target = {1: float(l_h[group].max() + clearance), -1: float(l_h[group].min() - clearance)}
    excess = {sd: max(abs(t) - limit, 0.0) for sd, t in target.items()}
    feasible = {sd: excess[sd] == 0.0 for sd in target}
    cost = {sd: abs(float(np.clip(t, -limit, limit)) - e_robot) for sd, t in target.items()}
    side, anchor = _choose_side(memory, cfg, group, ahead, l_h, first, target, excess, cost)
    any_feasible = feasible[-1] or feasible[1]
    offset = float(np.clip(target[side], -limit, limit))
    memory.side, memory.lateral, memory.ahead = side, float(l_h[anchor]), float(ahead[anchor])

    s_first = s_robot + float(ahead[group].min())
    s_last = s_robot + float(ahead[group].max())
    s_goal = s_robot + cfg.pursuit_distance
    goal = _point_at(line, s_goal, _profile(s_goal, s_first, s_last, offset, cfg))
    dist = max(float(np.hypot(*goal)), 1e-6)
    bearing = math.atan2(goal[1], goal[0])
    v = cfg.speed * max(math.cos(bearing), 0.25)
    w = float(np.clip(2.0 * v * math.sin(bearing) / dist, -w_max, w_max))
    return DetourPlan(
        side=side,
        offset=offset,
        feasible=any_feasible,
        action=np.array([v, w], dtype=np.float64),
        blockers=int(group.sum()),
        lateral=float(e_robot),
    )


def _standing_ahead(
    obs: dict[str, np.ndarray], line: _Polyline, cfg: DetourConfig, clearance: float, dt: float
) -> tuple[float, float, np.ndarray, np.ndarray] | None:
    """``(s_robot, e_robot, ahead, lateral)`` of the people standing on the path ahead.

    The robot's arclength and lateral offset on the path, and each blocking person's
    arclength ahead of the robot and lateral offset; ``None`` when nobody blocks.
    """
    pos, speed = observed_speeds(obs, dt)
    if pos.shape[0] == 0:
        return None
    (s_robot,), (e_robot,) = project(np.zeros((1, 2)), line)
    s_h, l_h = project(pos, line)
    ahead = s_h - s_robot
    block = (
        (speed <= cfg.standing_speed)
        & (np.abs(l_h) < clearance)
        & (ahead >= -cfg.behind)
        & (ahead <= cfg.lookahead)
    )
    if not block.any():
        return None
    return float(s_robot), float(e_robot), ahead[block], l_h[block]


def _choose_side(
    memory: DetourMemory,
    cfg: DetourConfig,
    group: np.ndarray,
    ahead: np.ndarray,
    l_h: np.ndarray,
    first: int,
    target: dict[int, float],
    excess: dict[int, float],
    cost: dict[int, float],
) -> tuple[int, int]:
    """``(side, anchor)``: the side to pass the group on, and the person it is anchored to."""
    feasible = {sd: excess[sd] == 0.0 for sd in target}
    # The group passed at the last step, if one of its people is still in this one.
    match = (
        np.flatnonzero(
            group
            & (np.abs(l_h - memory.lateral) <= cfg.same_group)
            & (ahead <= memory.ahead + cfg.same_group)
        )
        if memory.side != 0
        else np.zeros(0, dtype=np.int64)
    )
    if match.size:
        anchor = int(match[np.argmin(np.abs(l_h[match] - memory.lateral))])
        side = memory.side
        # Switch only to a feasible side that is clearly cheaper, or away from a side that
        # became infeasible by more than the hysteresis (a little short of room, the robot
        # squeezes by under the CVMM check rather than crossing between people).
        other_better = feasible[-side] and cost[-side] + cfg.hysteresis < cost[side]
        if other_better or (feasible[-side] and excess[side] > cfg.hysteresis):
            side = -side
        return side, anchor
    options = [sd for sd in (-1, 1) if feasible[sd]]
    if options:
        # Cheapest lateral travel; then more room to spare; then right (backup order).
        key = {sd: (round(cost[sd], 9), round(abs(target[sd]), 9), sd) for sd in options}
    else:
        key = {sd: (round(excess[sd], 9), round(cost[sd], 9), sd) for sd in (-1, 1)}
    return min(key, key=lambda sd: key[sd]), first
