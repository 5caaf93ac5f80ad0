"""Path-tracking MPC on SE(2): the a_MPC that the DR-MPC policy blends with.

The paper (Section II, "Path Tracking") tracks the taught path with the MPC of Sehn et al.:
a short horizon of unicycle kinematics, a pose-error cost against reference poses placed along
the path ahead of the robot at about the maximum speed, and hard input limits. The reference
code solves it by Gauss-Newton in a factor-graph library (83 ms median on our machine); here
the same problem is solved by real-time-iteration SQP with OSQP, well under a millisecond.

Formulation (N steps of ``dt``, inputs ``u_k = (v_k, w_k)``, states ``x_k = (x, y, theta)``):

* dynamics: the exact constant-``(v, w)`` arc of :func:`drmpc.core.geometry.unicycle_arc`, so the
  plan matches the simulator's integration;
* reference poses ``T_k = path.pose_at(s_k)``, ``s_k = s + sum of the reference spacings``,
  spacing ``ref_speed_ratio * v_max * dt`` clamped at the path end (and optionally shrunk by a
  deceleration limit), so near the goal the later references coincide with the goal and the
  plan brakes to stop on it instead of passing it;
* pose error of ``x_k`` in the frame of ``T_k``: along-track and cross-track position error and
  the wrapped heading error. This is the SE(2) error ``log(T_k^-1 X_k)`` without the left
  Jacobian on its translational part, identical to first order and exact on straight lines;
* input regularisation (speed towards the reference speed, turn rate towards zero), input-rate
  terms inside the horizon, a terminal weight on the last pose;
* hard box bounds ``v in [v_min, v_max]``, ``w in [-w_max, w_max]``.

Solver: the 2N inputs are the only decision variables (states eliminated by the rollout, a
"condensed" QP), so each Gauss-Newton subproblem is a dense 2N x 2N QP with box constraints.
The OSQP problem is created once with a fixed, full upper-triangular pattern for P and an
identity A; each iteration only updates ``Px`` and ``q``. The previous solution, shifted by
one step, warm-starts both the linearisation point and OSQP's primal and dual variables.
Iterations stop early when the input change is below ``tolerance``; a step that raises the
nonlinear cost is halved (at most three times).

Robustness: a failed first QP (solver error, unsolved status, non-finite numbers) returns the
previous plan shifted by one step, or after ``N - 1`` consecutive failures a pure-pursuit
command, clipped to the bounds and flagged ``fallback``. Near very sharp corners (well beyond
the unicycle's turning radius) standing still can be the optimum of the re-anchored problem;
the tracker then moves its reference anchor ahead along the path (at most ``stall_lead``)
until the plan moves, and keeps that anchor until the robot's own arclength passes it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from drmpc.control.mpc_config import MPCConfig, MPCResult
from drmpc.core.config import RobotConfig
from drmpc.core.geometry import unicycle_arc
from drmpc.scenario.path import ReferencePath

FloatArray = NDArray[np.float64]

REPLAY_LIMIT = 20_000
"""Solves since the last reset whose inputs a tracker records for :meth:`MPCTracker.after_restore`
(a training episode has a few hundred; beyond this the record is dropped)."""


ComplexArray = NDArray[np.complex128]


_TWO_PI = 2.0 * math.pi


# OSQP status values that carry a usable solution.
_QP_OK = (
    int(osqp.SolverStatus.OSQP_SOLVED),
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
)


class MPCTracker:
    """Real-time-iteration SQP path tracker (condensed QP solved by OSQP).

    Args:
        config: MPC parameters (default :class:`MPCConfig`).
        robot: robot limits ``v_min``, ``v_max``, ``w_max`` (default :class:`RobotConfig`).

    One tracker keeps one warm start and one OSQP workspace: use one per robot, and call
    :meth:`reset` when the robot is teleported. Not thread-safe.
    """

    def __init__(self, config: MPCConfig | None = None, robot: RobotConfig | None = None):
        self.config = config if config is not None else MPCConfig()
        self.robot = robot if robot is not None else RobotConfig()
        cfg, rob = self.config, self.robot
        if not (rob.v_max > rob.v_min >= 0 and rob.w_max > 0):
            raise ValueError("robot needs v_max > v_min >= 0 and w_max > 0")
        n = cfg.horizon
        m = 2 * n
        self._n = n
        self._dt = cfg.dt
        self._ds = cfg.ref_speed_ratio * rob.v_max * cfg.dt
        self._decel = cfg.stop_decel if cfg.stop_decel is not None else rob.max_linear_accel
        self._lb = np.tile([rob.v_min, -rob.w_max], n)
        self._ub = np.tile([rob.v_max, rob.w_max], n)
        self._stall_v = cfg.stall_threshold * rob.v_max
        self._stall_w = cfg.stall_threshold * rob.w_max
        # The truncated series of sinc and its derivative is exact to 1e-10 for |half| <= 0.5,
        # and cheaper than the guarded closed forms; bounds keep |w| <= w_max.
        self._series = 0.5 * cfg.dt * rob.w_max <= 0.5
        # lower[k, j] = 1 where step j precedes pose k+1 (j <= k).
        self._lower = np.tril(np.ones((n, n)))
        self._steps = np.arange(1, n + 1, dtype=np.float64)

        pos_w = np.full(n, math.sqrt(cfg.position_weight))
        head_w = np.full(n, math.sqrt(cfg.heading_weight))
        pos_w[-1] *= math.sqrt(cfg.terminal_weight)
        head_w[-1] *= math.sqrt(cfg.terminal_weight)
        self._sqrt_pos = pos_w
        self._sqrt_head = head_w
        # Jacobian rows are ordered (step k, component along/cross/heading), columns
        # (step j, input v/w). The heading rows are constant: d theta_k / d w_j = dt, j < k.
        jac = np.zeros((n, 3, n, 2))
        jac[:, 2, :, 1] = self._lower * cfg.dt * head_w[:, None]
        self._jac = jac
        self._jac_pos = jac[:, 0:2]
        self._jac_2d = jac.reshape(3 * n, m)

        # Constant quadratic part: regularisation and rates (about the reference inputs) and
        # the Levenberg-Marquardt damping.
        diff = np.zeros((max(n - 1, 0), n))
        for k in range(n - 1):
            diff[k, k], diff[k, k + 1] = -1.0, 1.0
        rate = diff.T @ diff
        h_reg = np.zeros((m, m))
        h_reg[0::2, 0::2] = cfg.speed_rate_weight * rate + cfg.speed_weight * np.eye(n)
        h_reg[1::2, 1::2] = cfg.turn_rate_weight * rate + cfg.turn_weight * np.eye(n)
        self._h_reg = h_reg
        self._h_const = h_reg + cfg.damping * np.eye(m)

        # Fixed P pattern: the full upper triangle in CSC (column-major) order, so each update
        # is a gather from the dense Hessian. Built from indices because scipy drops explicit
        # zeros, which would change the pattern.
        rows, cols = np.triu_indices(m)
        order = np.lexsort((rows, cols))
        rows, cols = rows[order], cols[order]
        self._p_gather = rows * m + cols
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=m))])
        self._p0 = sp.csc_matrix((np.ones(rows.size), rows, indptr), shape=(m, m))
        self._build_solver()

        self._prev_u: FloatArray | None = None
        self._prev_y: FloatArray | None = None
        self._prev_path: ReferencePath | None = None
        self._anchor = -math.inf
        self._fallback_streak = 0
        # The inputs (x, y, theta, s) of every solve since the last reset, flat; None once
        # past REPLAY_LIMIT. OSQP keeps scaled QP data of its own between solves, which no
        # API reads back, so after_restore rebuilds its workspace by replaying them.
        self._replay: list[float] | None = []

    # ------------------------------------------------------------------ public API

    def _build_solver(self) -> None:
        """Create the OSQP workspace (at construction and on every reset).

        A fresh workspace on reset makes a reset tracker plan exactly like a new one: OSQP
        keeps factorisation data between solves, which otherwise leaves ~1e-15 differences.
        """
        cfg = self.config
        m = self._p0.shape[0]
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            self._p0,
            np.zeros(m),
            sp.identity(m, format="csc"),
            self._lb,
            self._ub,
            verbose=False,
            eps_abs=cfg.osqp_eps_abs,
            eps_rel=cfg.osqp_eps_rel,
            max_iter=cfg.osqp_max_iter,
            rho=cfg.osqp_rho,
            adaptive_rho=cfg.osqp_adaptive_rho,
            polishing=cfg.osqp_polishing,
            warm_starting=True,
        )

        # The public OSQP.update/solve wrappers cost about 15 us per QP in bookkeeping for
        # derivatives (unused here) and result namespaces, as much as the solve itself.
        # osqp is pinned (1.1.3), so call its solver object directly when it has the expected
        # methods, else the public API.
        raw = getattr(self._osqp, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "solution", "info")
        self._raw = raw if raw is not None and all(hasattr(raw, a) for a in needed) else None

    def reset(self) -> None:
        """Forget the warm start and the reference anchor (episode start, teleport)."""
        self._build_solver()
        self._prev_u = None
        self._prev_y = None
        self._prev_path = None
        self._anchor = -math.inf
        self._fallback_streak = 0
        self._replay = []

    def after_restore(self) -> None:
        """Rebuild OSQP's workspace after :func:`drmpc.env.snapshot.restore` wrote this tracker.

        The solver carries rounding of earlier solves in its own scaled copy of the QP data,
        so a new workspace plans the next step a few 1e-16 differently. The solves since the
        last reset are replayed from their recorded inputs, which rebuilds the workspace bit
        for bit; the restored warm start and anchor are then kept. Past
        :data:`REPLAY_LIMIT` solves without a reset nothing is replayed (a long deployment;
        training episodes are far shorter).
        """
        keep = {k: getattr(self, k) for k in ("_prev_u", "_prev_y", "_anchor", "_fallback_streak")}
        inputs, path = self._replay, self._prev_path
        self.reset()
        if inputs is not None and path is not None:
            for i in range(0, len(inputs), 4):
                x, y, th, s = inputs[i : i + 4]
                self.solve((x, y, th), path, s)
        self._prev_path = path
        self._replay = inputs
        for k, v in keep.items():
            setattr(self, k, v)

    def solve(self, pose: ArrayLike, path: ReferencePath, s: float) -> MPCResult:
        """Plan N actions that track ``path`` from ``pose``.

        Args:
            pose: robot pose ``(x, y, theta)`` in the world frame.
            path: the path to track. Passing a different :class:`ReferencePath` object than the last
                call drops the warm start.
            s: the robot's arclength on ``path`` (from :meth:`ReferencePath.localise`); clamped to
                ``[0, path.length]``.

        Returns:
            The :class:`MPCResult`; its actions are always finite and within bounds.

        Raises:
            ValueError: ``pose`` is not three finite numbers or ``s`` is not finite.
        """
        t0 = time.perf_counter()
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.shape != (3,):
            raise ValueError(f"pose must be (x, y, theta), got shape {np.shape(pose)}")
        x0, y0, th0 = float(p[0]), float(p[1]), float(p[2])
        if not (math.isfinite(x0) and math.isfinite(y0) and math.isfinite(th0)):
            raise ValueError(f"pose must be finite, got {p.tolist()}")
        s = float(s)
        if not math.isfinite(s):
            raise ValueError(f"arclength s must be finite, got {s}")
        if path is not self._prev_path:
            self.reset()
            self._prev_path = path
        if self._replay is not None:
            self._replay.extend((x0, y0, th0, s))
            if len(self._replay) > 4 * REPLAY_LIMIT:
                self._replay = None

        n, length = self._n, path.length
        s = min(max(s, 0.0), length)
        lead_cap = min(s + self.config.stall_lead, length)
        s_ref = min(max(s, self._anchor), lead_cap)

        if self._prev_u is not None:
            u0 = np.empty(2 * n)
            u0[:-2] = self._prev_u[2:]
            u0[-2:] = self._prev_u[-2:]
            y0_dual = np.zeros(2 * n)
            if self._prev_y is not None:
                y0_dual[:-2] = self._prev_y[2:]
                y0_dual[-2:] = self._prev_y[-2:]
        else:
            u0 = None
            y0_dual = np.zeros(2 * n)

        while True:
            ref = self._references(path, s_ref)
            u_init = u0 if u0 is not None else self._cold_guess(x0, y0, th0, ref)
            plan = self._plan(x0, y0, th0, ref, u_init, y0_dual)
            if plan.u is None:
                return self._fallback(x0, y0, th0, ref, plan.status, t0)
            # A tracker should never stand still away from the goal. Where the path turns
            # sharply the nearest references can pull in opposite directions and standing
            # still is a fixed point of the re-anchored problem; moving the anchor ahead
            # (up to stall_lead) breaks it.
            stalled = abs(plan.u[0]) <= self._stall_v and abs(plan.u[1]) <= self._stall_w
            if not stalled or s_ref + self._ds >= lead_cap:
                break
            s_ref = min(s_ref + self._ds, lead_cap)

        self._anchor = s_ref
        self._prev_u = plan.u
        self._prev_y = plan.y
        self._fallback_streak = 0
        return MPCResult(
            actions=plan.u.reshape(n, 2).copy(),
            states=plan.states,
            status=plan.status,
            fallback=False,
            iterations=plan.iterations,
            solve_time=time.perf_counter() - t0,
            cost=plan.cost,
        )

    # ------------------------------------------------------------------ internals

    def _references(self, path: ReferencePath, s: float) -> _Reference:
        """Reference poses for steps 1..N from arclength ``s``, clamped at the path end."""
        n, dt, ds, length = self._n, self._dt, self._ds, path.length
        decel = self._decel
        if decel is None or length - s > n * ds + 0.5 * (ds / dt) ** 2 / decel:
            s_k = np.minimum(s + ds * self._steps, length)
        else:
            # Brake along v = sqrt(2 a d) so that the reference stops on the goal.
            cur, s_list = s, []
            for _ in range(n):
                v = min(ds / dt, math.sqrt(2.0 * decel * max(length - cur, 0.0)))
                cur = min(cur + v * dt, length)
                s_list.append(cur)
            s_k = np.asarray(s_list)
        poses = path.poses_at(s_k)
        u_target = np.zeros(2 * n)
        u_target[0] = s_k[0] - s
        u_target[2::2] = s_k[1:] - s_k[:-1]
        u_target *= 1.0 / dt
        return _Reference(
            poses=poses,
            z=poses[:, 0] + 1j * poses[:, 1],
            rot=self._sqrt_pos * np.exp(-1j * poses[:, 2]),
            u_target=u_target,
        )

    def _evaluate(
        self, x0: float, y0: float, th0: float, u: FloatArray, ref: _Reference, jacobian: bool
    ) -> tuple[float, FloatArray, FloatArray, ComplexArray, FloatArray] | None:
        """Roll out ``u`` and evaluate the weighted pose residuals.

        Positions are complex numbers so that rotating a residual or a derivative into the
        reference frame is one multiplication.

        Returns:
            ``(cost, residuals (3N,), jacobian (3N, 2N), positions (N,) complex,
            headings (N,) unwrapped)`` for poses 1..N, or ``None`` if anything is non-finite.
            Without ``jacobian`` the returned Jacobian is stale and must not be used.
        """
        n, dt = self._n, self._dt
        v = u[0::2]
        w = u[1::2]
        half = (0.5 * dt) * w
        theta = th0 + dt * np.cumsum(w)
        mid = theta - half
        if self._series:
            z2 = half * half
            sinc = 1.0 - z2 / 6.0 * (1.0 - z2 / 20.0 * (1.0 - z2 / 42.0 * (1.0 - z2 / 72.0)))
        else:
            hs = np.where(np.abs(half) < 1e-4, 1.0, half)
            sinc = np.where(np.abs(half) < 1e-4, 1.0 - half * half / 6.0, np.sin(hs) / hs)
        em = np.exp(1j * mid)
        step_dir = (dt * sinc) * em  # d p_{j+1} / d v_j, also the step per unit speed
        z = (x0 + 1j * y0) + np.cumsum(v * step_dir)
        res = np.empty((n, 3))
        err = (z - ref.z) * ref.rot
        res[:, 0] = err.real
        res[:, 1] = err.imag
        res[:, 2] = ((theta - ref.poses[:, 2] + math.pi) % _TWO_PI - math.pi) * self._sqrt_head
        r = res.reshape(-1)
        cost = 0.5 * float(r @ r)
        if not math.isfinite(cost):
            return None
        if jacobian:
            # d p_k / d w_j = v_j dt^2/2 (sinc'_j + i sinc_j) e^{i mid_j}
            #                 + i dt (p_k - p_{j+1})            for j < k.
            if self._series:
                dsinc = -half / 3.0 * (1.0 - z2 / 10.0 * (1.0 - z2 / 28.0 * (1.0 - z2 / 54.0)))
            else:
                sh, ch = np.sin(hs), np.cos(hs)
                dsinc = np.where(np.abs(half) < 1e-4, -half / 3.0, (hs * ch - sh) / (hs * hs))
            own = ((0.5 * dt * dt) * v * (dsinc + 1j * sinc)) * em
            d_w = own[None, :] + (1j * dt) * (z[:, None] - z[None, :])
            rot = ref.rot[:, None] * self._lower
            d_v = rot * step_dir[None, :]
            d_w *= rot
            jp = self._jac_pos
            jp[:, 0, :, 0] = d_v.real
            jp[:, 1, :, 0] = d_v.imag
            jp[:, 0, :, 1] = d_w.real
            jp[:, 1, :, 1] = d_w.imag
        return cost, r, self._jac_2d, z, theta

    def _plan(
        self,
        x0: float,
        y0: float,
        th0: float,
        ref: _Reference,
        u: FloatArray,
        y: FloatArray,
    ) -> _Plan:
        """Gauss-Newton SQP from the initial inputs ``u`` (``_Plan.u is None`` on failure)."""
        cfg = self.config
        np.minimum(np.maximum(u, self._lb, out=u), self._ub, out=u)
        ev = self._evaluate(x0, y0, th0, u, ref, jacobian=True)
        if ev is None:
            return _Plan(None, y, "non-finite initial guess", 0, math.nan, _EMPTY)
        d = u - ref.u_target
        hd = self._h_reg @ d
        cost = ev[0] + 0.5 * float(d @ hd)
        r, jac, z, theta = ev[1], ev[2], ev[3], ev[4]
        status = "iteration_limit"
        iterations = 0
        for it in range(cfg.max_iterations):
            h = jac.T @ jac
            h += self._h_const
            # Gauss-Newton model about u in the absolute inputs (the box bounds stay fixed):
            # q = J^T r - (J^T J + damping) u - H_reg u_target.
            q = jac.T @ r - h @ u + hd
            try:
                u_qp, y_qp, ok, reason = self._solve_qp(q, h.ravel()[self._p_gather], u, y)
            except Exception as exc:  # noqa: BLE001 - any solver error must fall back
                u_qp, y_qp, ok, reason = u, y, False, f"osqp error {type(exc).__name__}"
            if ok and not np.all(np.isfinite(u_qp)):
                ok, reason = False, "non-finite qp solution"
            if not ok:
                if it == 0:
                    return _Plan(None, y, reason, iterations, math.nan, _EMPTY)
                break  # keep the last accepted iterate, which came from a solved QP
            iterations += 1
            y = y_qp
            # OSQP meets the bounds only to its tolerance; a_MPC must meet them exactly.
            np.minimum(np.maximum(u_qp, self._lb, out=u_qp), self._ub, out=u_qp)
            delta = u_qp - u
            step = float(np.max(np.abs(delta)))
            last = step < cfg.tolerance or it == cfg.max_iterations - 1
            # Backtrack when the full step goes uphill on the nonlinear cost (large heading
            # changes); a short enough step of a convex QP about u is a descent direction.
            alpha = 1.0
            accepted = None
            for _ in range(4):
                u_try = u_qp if alpha == 1.0 else u + alpha * delta
                ev = self._evaluate(x0, y0, th0, u_try, ref, jacobian=not last)
                if ev is not None:
                    d = u_try - ref.u_target
                    hd_try = self._h_reg @ d
                    c_try = ev[0] + 0.5 * float(d @ hd_try)
                    accepted = (u_try, c_try, hd_try, ev)
                    if c_try <= cost + 1e-9 * (1.0 + cost):
                        break
                alpha *= 0.5
            if accepted is None:
                break
            u, cost, hd, ev = accepted
            r, jac, z, theta = ev[1], ev[2], ev[3], ev[4]
            if step < cfg.tolerance:
                status = "converged"
                break
        states = np.empty((self._n + 1, 3))
        states[0] = (x0, y0, (th0 + math.pi) % _TWO_PI - math.pi)
        states[1:, 0] = z.real
        states[1:, 1] = z.imag
        states[1:, 2] = (theta + math.pi) % _TWO_PI - math.pi
        return _Plan(u, y if np.all(np.isfinite(y)) else None, status, iterations, cost, states)

    def _solve_qp(
        self, q: FloatArray, px: FloatArray, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray, bool, str]:
        """Update, warm-start and solve the QP: ``(x, y, ok, reason)``."""
        raw = self._raw
        if raw is not None:
            raw.update_data_vec(q=q, l=None, u=None)
            raw.update_data_mat(P_x=px, P_i=None, A_x=None, A_i=None)
            raw.warm_start(x, y)
            raw.solve()
            info = raw.info
            ok = int(info.status_val) in _QP_OK
            sol = raw.solution
            return (
                np.array(sol.x, dtype=np.float64),
                np.array(sol.y, dtype=np.float64),
                ok,
                "" if ok else f"qp {info.status}",
            )
        self._osqp.update(q=q, Px=px)
        self._osqp.warm_start(x=x, y=y)
        out = self._osqp.solve(raise_error=False)
        ok = int(out.info.status_val) in _QP_OK
        return (
            np.array(out.x, dtype=np.float64),
            np.array(out.y, dtype=np.float64),
            ok,
            "" if ok else f"qp {out.info.status}",
        )

    def _rollout(self, x0: float, y0: float, th0: float, u: FloatArray) -> FloatArray:
        """Exact-arc rollout of ``u`` (for fallback plans): ``(N + 1, 3)`` wrapped poses."""
        out = np.empty((self._n + 1, 3))
        out[0] = (x0, y0, (th0 + math.pi) % _TWO_PI - math.pi)
        x, y, th = x0, y0, th0
        for k in range(self._n):
            nx, ny, nth = unicycle_arc(x, y, th, u[2 * k], u[2 * k + 1], self._dt)
            x, y, th = float(nx), float(ny), float(nth)
            out[k + 1] = (x, y, th)
        return out

    def _cold_guess(self, x0: float, y0: float, th0: float, ref: _Reference) -> FloatArray:
        """Initial inputs without a warm start: the pure-pursuit command held for N steps."""
        return np.tile(self._pursuit(x0, y0, th0, ref), self._n)

    def _pursuit(self, x0: float, y0: float, th0: float, ref: _Reference) -> FloatArray:
        """A pure-pursuit-like command towards the last reference pose, inside the bounds."""
        rob, dt = self.robot, self._dt
        tx, ty, tth = (float(c) for c in ref.poses[-1])
        dx, dy = tx - x0, ty - y0
        c, s = math.cos(th0), math.sin(th0)
        fx, fy = c * dx + s * dy, -s * dx + c * dy
        dist = math.hypot(fx, fy)
        if dist < 0.05:
            # On the target (the goal): turn on the spot to its heading.
            err = (tth - th0 + math.pi) % _TWO_PI - math.pi
            return np.array([rob.v_min, min(max(err / dt, -rob.w_max), rob.w_max)])
        alpha = math.atan2(fy, fx)
        if abs(alpha) > 0.5 * math.pi:
            return np.array([rob.v_min, math.copysign(rob.w_max, alpha)])
        v_ref = float(np.max(ref.u_target[0::2]))
        v = min(v_ref, dist / (self._n * dt)) * math.cos(alpha)
        v = min(max(v, rob.v_min), rob.v_max)
        # Pure-pursuit curvature 2 sin(alpha) / distance, with a speed floor so that the robot
        # still turns towards the target when it is slow.
        w = 2.0 * max(v, 0.25 * rob.v_max) * math.sin(alpha) / dist
        return np.array([v, min(max(w, -rob.w_max), rob.w_max)])

    def _fallback(
        self, x0: float, y0: float, th0: float, ref: _Reference, reason: str, t0: float
    ) -> MPCResult:
        """Shifted previous plan (up to N - 1 consecutive failures), else pure pursuit."""
        n = self._n
        if self._prev_u is not None and self._fallback_streak < n - 1:
            u = np.empty(2 * n)
            u[:-2] = self._prev_u[2:]
            u[-2:] = self._prev_u[-2:]
        else:
            u = np.tile(self._pursuit(x0, y0, th0, ref), n)
        if not np.all(np.isfinite(u)):
            u = np.tile([self.robot.v_min, 0.0], n)
        np.clip(u, self._lb, self._ub, out=u)
        self._fallback_streak += 1
        self._prev_u = u
        self._prev_y = None
        return MPCResult(
            actions=u.reshape(n, 2).copy(),
            states=self._rollout(x0, y0, th0, u),
            status=f"fallback:{reason}",
            fallback=True,
            iterations=0,
            solve_time=time.perf_counter() - t0,
        )


@dataclass(frozen=True)
class _Reference:
    """Per-solve reference data.

    Poses ``(N, 3)``, their positions as complex numbers, the weighted inverse rotations
    ``sqrt(w_pos) e^{-i theta_ref}`` and the reference inputs ``(2N,)`` that the
    regularisation pulls towards.
    """

    poses: FloatArray
    z: ComplexArray
    rot: ComplexArray
    u_target: FloatArray


@dataclass(frozen=True)
class _Plan:
    """What one SQP run returns to :meth:`MPCTracker.solve`."""

    u: FloatArray | None
    y: FloatArray | None
    status: str
    iterations: int
    cost: float
    states: FloatArray


_EMPTY = np.empty((0, 3))
