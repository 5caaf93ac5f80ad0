"""Learning on the robot: the per-tick loop of the paper's real-world training (Section VII).

A ROS node (or any loop) that drives the robot calls :meth:`RobotLearner.tick` where it would
call :meth:`Controller.tick <drmpc.runtime.controller.Controller.tick>`. Each tick it

1. swaps in the newest weights the learner published (between ticks, so a decision never
   mixes two networks),
2. ticks the controller (exploring, when its config says so),
3. turns the decision step into a transition with
   :class:`~drmpc.runtime.experience.TransitionBuilder` (the paper's rewards, terminations,
   soft resets and outlier filtering),
4. sends it to the learner over the link (:class:`~drmpc.runtime.streaming.RobotLink`), and
   records it to an MCAP experience log if one is given.

The paper's pause ("after every 500 experience tuples, we paused data collection to allow
the model to update"): the link's ``pause_every``-th transition is sent, the tick returns a
*stop* (``paused`` set), and the next tick waits for the learner's weights before it decides,
with the base standing still meanwhile. :meth:`RobotLink.send
<drmpc.runtime.streaming.RobotLink.send>` would instead block right after sending, while the
base still executes the last command; so this loop sends and waits in two steps. The pause is
far longer than a period, so the transition across it is never made.

Soft resets: after a terminal event :attr:`LearnerTick.recovering` is set until the state is
non-terminal again. Meanwhile the node should execute its recovery (the operator's joystick,
or a scripted back-off) instead of the returned command, and keep calling :meth:`tick` so that
the histories follow the robot; none of those ticks becomes experience.

Example (a ROS 2 node's timer callback, 5 Hz as the paper's robot)::

    ctrl = Controller("policy.pt", taught_path, config=ControllerConfig(explore=True))
    link = RobotLink("tcp://learner:5555")
    with ExperienceLogWriter("robot.mcap") as log:
        loop = RobotLearner(ctrl, link, log=log)
        loop.start()                        # waits for the learner's first weights
        ...                                 # every tick:
        out = loop.tick(now, pose, odom_vw, [(tr.id, *tr.position) for tr in tracks],
                        people_velocities=[tr.velocity for tr in tracks])
        publish(recovery_command() if out.recovering else out.command.action)
        ...
        loop.close()
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from drmpc.runtime.controller import Command, Controller
from drmpc.runtime.experience import Experience, ExperienceConfig, TransitionBuilder

if TYPE_CHECKING:
    from drmpc.runtime.experience_log import ExperienceLogWriter
    from drmpc.runtime.wire import PolicyWeights

__all__ = ["LearnerTick", "RobotLearner"]


class _Sender(Protocol):
    sent: int

    def send(self, tr: Any) -> None: ...


class _Link(Protocol):
    """What :class:`RobotLearner` uses of :class:`~drmpc.runtime.streaming.RobotLink`."""

    sender: _Sender
    pause_every: int
    pause_s: float

    def connect(self) -> PolicyWeights: ...
    def wait(self, transitions: int, what: str) -> PolicyWeights: ...
    def poll(self) -> PolicyWeights | None: ...
    def close(self, bye: bool = True) -> None: ...


@dataclass(frozen=True)
class LearnerTick:
    """What one :meth:`RobotLearner.tick` did.

    Attributes:
        command: the command to send to the base (a stop while pausing).
        transition: the transition this tick completed and sent, else ``None``.
        recovering: a terminal event awaits the soft reset: execute the recovery instead of
            ``command``.
        paused: the learner's pause is due: ``command`` is a stop, and the next tick waits for
            the learner's weights.
        weights_version: version of the weights the controller runs (``None``: the
            checkpoint's).
    """

    command: Command
    transition: Experience | None
    recovering: bool
    paused: bool
    weights_version: int | None


class RobotLearner:
    """The robot side of learning from real experience: controller, rewards, link, log.

    Args:
        controller: a controller running a checkpoint of the model the learner trains
            (``ControllerConfig(explore=True)`` to explore as in training).
        link: the connection to ``drmpc learner`` (a :class:`~drmpc.runtime.streaming.RobotLink`).
        config: rewards and chain rules of the transitions; use the learner's reward scales.
        log: an open MCAP experience log that records every transition sent, or ``None``.
    """

    def __init__(
        self,
        controller: Controller,
        link: _Link,
        config: ExperienceConfig | None = None,
        log: ExperienceLogWriter | None = None,
    ):
        self.controller = controller
        self.link = link
        self.log = log
        self.builder = TransitionBuilder.for_controller(controller, config)
        self.start_step = 0
        """The learner's transition count at :meth:`start` (the exploration schedule goes on
        from there, so a restarted robot does not explore as if the run were new)."""
        self._total: int | None = None
        self._pause_pending = False
        self._started = False

    @property
    def sent(self) -> int:
        """Transitions sent in this session."""
        return self.link.sender.sent

    def start(self) -> PolicyWeights:
        """Connect: wait for the learner's weights, load them, follow its schedule.

        Raises:
            RuntimeError: no weights within the link's timeout.
        """
        w = self.link.connect()
        self._load(w)
        self.start_step = int(w.transitions)
        train = w.config.get("train", {}) if isinstance(w.config, dict) else {}
        total = train.get("steps") if isinstance(train, dict) else None
        self._total = int(total) if isinstance(total, int) and total > 0 else None
        self.controller.set_data_step(self.start_step, self._total)
        self._started = True
        return w

    def tick(
        self,
        t: float,
        pose: ArrayLike | None,
        velocity: ArrayLike | None,
        people: Sequence[Sequence[float]] | ArrayLike | None = (),
        people_stamp: float | None = None,
        people_velocities: Sequence[Sequence[float]] | ArrayLike | None = None,
    ) -> LearnerTick:
        """One control tick with learning (inputs as :meth:`Controller.tick`).

        Args:
            t: tick time in seconds.
            pose: ``(x, y, theta)``, or ``None`` when no new pose arrived.
            velocity: measured ``(v, w)`` executed over the last period.
            people: tracked people as ``(id, x, y)`` rows.
            people_stamp: time the people were observed (``None``: ``t``).
            people_velocities: ``(vx, vy)`` per row of ``people`` from the tracker, for the
                disturbance reward; ``None``: finite differences between ticks.

        Returns:
            The :class:`LearnerTick`.

        Raises:
            RuntimeError: :meth:`start` was not called, the learner's queue is full, or it
                did not answer a pause in time.
            ValueError: a malformed input (see :meth:`Controller.tick`).
        """
        if not self._started:
            raise RuntimeError("call RobotLearner.start() before tick()")
        if self._pause_pending:
            # The base has stood still since the stop of the last tick.
            n = self.sent
            t0 = time.monotonic()
            self._load(self.link.wait(n, f"the updates of {n} transitions"))
            self.link.pause_s += time.monotonic() - t0
            self._pause_pending = False
            self.builder.break_chain()
        else:
            w = self.link.poll()
            if w is not None:
                self._load(w)
        cmd = self.controller.tick(t, pose, velocity, people, people_stamp)
        rec = self.controller.last_tick
        exp = None
        if rec is not None and rec.t == cmd.t:
            if people_velocities is not None and rec.people.shape[0]:
                rec = replace(rec, people_velocities=_velocities(people_velocities, rec, people))
            exp = self.builder.add(rec)
        if exp is not None:
            self.link.sender.send(exp.to_transition())
            if self.log is not None:
                self.log.log_transition(
                    exp.t,
                    exp.obs,
                    exp.executed_action,
                    exp.reward,
                    exp.next_obs,
                    exp.terminated,
                    cell=exp.cell,
                    reward_terms=exp.reward_terms,
                )
            self.controller.set_data_step(self.start_step + self.sent, self._total)
            every = self.link.pause_every
            if every > 0 and self.sent % every == 0:
                self._pause_pending = True
                cmd = replace(cmd, v=0.0, w=0.0)
        return LearnerTick(
            command=cmd,
            transition=exp,
            recovering=self.builder.recovering,
            paused=self._pause_pending,
            weights_version=self.controller.weights_version,
        )

    def close(self, bye: bool = True) -> None:
        """Say goodbye to the learner (``bye``) and close the link."""
        self.link.close(bye=bye)

    def _load(self, w: PolicyWeights) -> None:
        current = self.controller.weights_version
        if current is None or w.version > current:
            self.controller.load_weights(w)


def _velocities(given: Any, rec: Any, people: Any) -> np.ndarray:
    """The tracker's velocities for the rows the controller used (stale people: none)."""
    v = np.asarray(given, dtype=np.float64).reshape(-1, 2)
    rows = np.asarray(people, dtype=np.float64).reshape(-1, 3)
    if v.shape[0] != rows.shape[0]:
        raise ValueError(
            f"people_velocities must have one (vx, vy) per person: {v.shape[0]} for "
            f"{rows.shape[0]} people"
        )
    by_id = {int(pid): v[i] for i, pid in enumerate(rows[:, 0])}
    return np.array([by_id[int(pid)] for pid in rec.people[:, 0]], dtype=np.float64)
