"""The MPC path tracker's settings and result (paper Section IV and the appendix)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from drmpc.core.bounds import Bound, check_bounds, non_negative, positive, require

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MPCConfig:
    """Path-tracking MPC parameters.

    Sources: ``paper`` (DR-MPC, Han et al.), ``ref`` (the authors' code; listed in
    docs/defaults.md) or ``here`` (chosen and tuned in this project, where neither gives
    a number; the reference code's cost weights are not recorded).

    Attributes:
        horizon: N, planning steps (ref: 4, i.e. 1 s).
        dt: planning step in seconds (paper/ref: 0.25 s, the control period).
        ref_speed_ratio: reference poses advance ``ref_speed_ratio * v_max * dt`` along the
            path per step (ref: 0.99; slightly below v_max so the plan stays feasible).
        position_weight: weight on the squared along- and cross-track position error per step,
            per m^2 (here: 4; ref: pose-error cost of Sehn et al.).
        heading_weight: weight on the squared wrapped heading error per step, per rad^2
            (here: 0.5).
        terminal_weight: multiplier on the last step's pose-error weights (here: 2).
        speed_weight: weight on ``(v_k - v_ref_k)^2``, the reference speed of step k being its
            reference spacing over ``dt`` (here: 0.05). Near the goal the spacing, and so the
            target speed, falls to zero.
        turn_weight: weight on ``w_k^2`` (here: 0.02).
        speed_rate_weight: weight on the change of ``v_k - v_ref_k`` between consecutive steps
            inside the horizon (here: 0.05); relative to the reference so that it never
            resists the braking the reference asks for at the goal.
        turn_rate_weight: weight on ``(w_k - w_{k-1})^2`` inside the horizon (here: 0.05).
        damping: Levenberg-Marquardt damping on the step ``u - u_lin`` (here: 1e-3; ref: the
            reference code uses Gauss-Newton / Levenberg-Marquardt). Keeps every QP strictly
            convex.
        max_iterations: SQP (Gauss-Newton) iterations per solve; 1 is plain real-time
            iteration (here: 3, with early exit).
        tolerance: SQP convergence when the largest input change of an iteration is below
            this (here: 1e-3, in m/s and rad/s).
        stop_decel: if set, the reference speed near the goal is capped at
            ``sqrt(2 * stop_decel * remaining)`` m/s so the plan brakes gradually; ``None``
            uses the robot's ``max_linear_accel`` (``None`` there: brake in the last step,
            which a kinematic unicycle can do).
        stall_lead: how far (metres of arclength) the reference anchor may move ahead of the
            robot's own arclength when the plan would stand still away from the goal (here:
            2.0). Only sharp path corners cause such a stall; see :meth:`MPCTracker.solve`.
        stall_threshold: the plan "stands still" when its first ``|v|`` and ``|w|`` are both
            at most this fraction of ``v_max`` and ``w_max`` (here: 0.05).
        osqp_eps_abs: OSQP absolute tolerance (here: 1e-5).
        osqp_eps_rel: OSQP relative tolerance (here: 1e-5).
        osqp_max_iter: OSQP iteration cap per QP (here: 1000; closed-loop QPs take about 25
            ADMM iterations, poses tens of metres off the path up to about 400).
        osqp_rho: OSQP ADMM step (here: 0.1, OSQP's default).
        osqp_adaptive_rho: let OSQP adapt its step size across solves (here: off, so that a
            solve depends only on its inputs and the explicit warm start, never on the
            solver's history; a reset or a resumed run then plans bit-identically).
        osqp_polishing: OSQP solution polishing (here: off; costs time, bounds are clipped
            exactly afterwards anyway).
    """

    horizon: int = 4
    dt: float = 0.25
    ref_speed_ratio: float = 0.99
    position_weight: float = 4.0
    heading_weight: float = 0.5
    terminal_weight: float = 2.0
    speed_weight: float = 0.05
    turn_weight: float = 0.02
    speed_rate_weight: float = 0.05
    turn_rate_weight: float = 0.05
    damping: float = 1e-3
    max_iterations: int = 3
    tolerance: float = 1e-3
    stop_decel: float | None = None
    stall_lead: float = 2.0
    stall_threshold: float = 0.05
    osqp_eps_abs: float = 1e-5
    osqp_eps_rel: float = 1e-5
    osqp_max_iter: int = 1000
    osqp_rho: float = 0.1
    osqp_adaptive_rho: bool = False
    osqp_polishing: bool = False

    BOUNDS: ClassVar[Mapping[str, Bound]] = {
        "horizon": positive(200, integer=True),
        "max_iterations": positive(1000, integer=True),
        "tolerance": positive(1.0),
        "osqp_eps_abs": non_negative(1.0),
        "osqp_eps_rel": non_negative(1.0),
        "osqp_max_iter": positive(10_000_000, integer=True),
        "osqp_rho": positive(1e6),
    }

    def __post_init__(self) -> None:
        check_bounds(self)
        require(
            self,
            self.osqp_eps_abs > 0 or self.osqp_eps_rel > 0,
            "osqp_eps_abs",
            "and osqp_eps_rel must not both be 0 (OSQP could never stop)",
        )
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if not 0 < self.ref_speed_ratio <= 1:
            raise ValueError(f"ref_speed_ratio must be in (0, 1], got {self.ref_speed_ratio}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        weights = (
            self.position_weight,
            self.heading_weight,
            self.terminal_weight,
            self.speed_weight,
            self.turn_weight,
            self.speed_rate_weight,
            self.turn_rate_weight,
            self.damping,
        )
        if any(not (math.isfinite(x) and x >= 0) for x in weights):
            raise ValueError("MPC weights must be finite and non-negative")
        if self.position_weight + self.heading_weight <= 0:
            raise ValueError("position_weight or heading_weight must be positive")
        if not (math.isfinite(self.stall_lead) and self.stall_lead >= 0):
            raise ValueError(f"stall_lead must be finite and >= 0, got {self.stall_lead}")
        if not 0 <= self.stall_threshold < 1:
            raise ValueError(f"stall_threshold must be in [0, 1), got {self.stall_threshold}")
        if self.stop_decel is not None and not self.stop_decel > 0:
            raise ValueError(f"stop_decel must be positive or None, got {self.stop_decel}")


@dataclass(frozen=True)
class MPCResult:
    """One MPC solve.

    Attributes:
        actions: ``(N, 2)`` planned ``(v, w)``, always finite and inside the robot's bounds;
            ``actions[0]`` is a_MPC.
        states: ``(N + 1, 3)`` poses of the plan's exact-arc rollout, ``states[0]`` the input
            pose, headings wrapped to [-pi, pi).
        status: ``"converged"`` (SQP step below tolerance), ``"iteration_limit"`` (the SQP
            budget ran out on a valid iterate, normal for real-time iteration), or, with
            ``fallback``, ``"fallback:<reason>"``.
        fallback: the plan is the shifted previous plan or a pure-pursuit command, not an
            optimiser solution.
        iterations: SQP iterations run (QP solves).
        solve_time: wall time of :meth:`MPCTracker.solve` in seconds.
        cost: the nonlinear cost of the returned plan.
    """

    actions: FloatArray
    states: FloatArray
    status: str
    fallback: bool
    iterations: int
    solve_time: float
    cost: float = float("nan")
