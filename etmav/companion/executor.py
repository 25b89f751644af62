"""The executor side of the plan link, for the three axes of one vehicle.

It holds the current plan of each axis (evaluated exactly by
:class:`~etmav.control.plan_eval.PlanEvaluator`), answers the reference x*(τ), u*(τ) for the
setpoints, and evaluates the trigger on every state sample; a firing trigger becomes an event
report on the plan link and the axis waits for its new plan (one report per axis in flight).
Two strategies:

- ``per_axis`` (the paper): three independent triggers, |x_i − x_i*|_W ≥ δ or τ_i ≥ η_i;
- ``full``: the 9-state vehicle, one trigger on the weighted error over all nine components and
  the first of the three timers, so that every event re-plans the three axes together.

Periodic MPC (``controller.trigger: periodic``) is time-triggered: an axis reports every
``period_s`` of its own sample times, answered or not (as a sampled-data controller on a
network does: the sampler does not wait for the channel); a plan older than the newest one
it has is stale and refused (counted).

A new plan starts where the setpoints already sent stop flying the old one and the plan link
has brought it back (:mod:`etmav.companion.plan_delay`): a report carries that time and the state
predicted there; until then the old plan stays the reference and the axis' trigger waits.
Periodic MPC is given the same prediction (a baseline without the delay compensation the
event-triggered executor has would be a straw man): its reports, too, carry the state
predicted where their plan will act, along the plan flown at the sample. With a horizon
longer than its period several plans are on their way at once: each is queued on its arrival
and flies from its start until the next one's. Its modes and jump map are the planner's, the
same as the event-triggered controller's.

The state a sample gives the trigger and a report is its measured position and velocity and,
by default (``estimation.plan_acceleration: commanded``), the acceleration the reference
commands at that instant: the triple integrator's third state is the setpoints' own, held by
the rotors and the attitude loop, as the jerk is the plans' input. The thrust model's
acceleration from the measured attitude (``modelled``) differs from it by the attitude loop's
lag: in gusts that lag alone was 0.2 m/s^2 rms, which at the trigger's weight fired it at every
round trip, and every plan started from an acceleration the setpoints were about to correct
(measured: 22 send-on-delta events a second and a docking 0.1-2 m off in a 4 m/s wind with
1 m/s gusts, against 8 a second and 6-35 cm with the commanded one; under motion-capture noise
the docking error fell from 2.3 to 0.8 cm). What the rotors do not make shows in the velocity
a moment later, and the trigger sees it there.

Before the scenario a leg may be flown along a launch quintic instead of plans (see
:mod:`etmav.control.quintic`). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from etmav.companion.plan_delay import (
    NOTHING_COMMITTED,
    Commitment,
    PlanLinkDelay,
    carried,
    state_ahead,
)
from etmav.control.controller import (
    MODE_LQR,
    EventReport,
    Plan,
    dual_mode_triple_integrator,
    make_trigger,
)
from etmav.control.plan_eval import PlanEvaluator, Reference
from etmav.control.quintic import QuinticReference
from etmav.control.trigger import DELTA, TIMER, Trigger, weighted_error
from etmav.core.daemon_config import DaemonConfig
from etmav.scheduler.plan_link import PlanLink
from etmav.vehicle.estimation import StateSample

#: The reason of the report that asks for the first plan of a leg (not an event).
START = "start"
#: Samples arrive on the autopilot's clock with its jitter: a periodic trigger fires on the
#: sample within this of the period (so a 20 ms period at 50 Hz fires on every sample).
PERIODIC_SLACK_S = 1e-3
#: The launch is not flown again from the measured state this close to its end (s).
LAUNCH_MIN_LEFT_S = 0.5
#: Reports remembered per axis while on their way (periodic MPC at 100 Hz over a 1 s round trip).
IN_FLIGHT_MAX = 128
#: A plan answers the report whose plan start it has, to within this (s; the wire's float).
MATCH_S = 1e-4
#: The reference before any plan: hover, level.
HOVER: tuple[Reference, ...] = ((0.0, 0.0, 0.0, 0.0),) * 3


def hover(t: float) -> list[Reference]:
    """The reference of a hover at any time ``t``."""
    return list(HOVER)


@dataclass(frozen=True)
class Answered:
    """A report the planner answered: the axis, the report, the mode before, the plan."""

    axis: int
    report: EventReport
    mode_before: int
    plan: Plan


def _report(seq: int, t: float, x: Sequence[float] | np.ndarray, reason: str) -> EventReport:
    """The report on plan ``seq``; 0 for a plan of the executor's own (its hold, seq < 0)."""
    return EventReport(max(seq, 0), float(t), (float(x[0]), float(x[1]), float(x[2])), reason)


class AxisExecutor:
    """Plans in, reference and event reports out. ``model``: ``per_axis`` or ``full``."""

    def __init__(self, cfg: DaemonConfig) -> None:
        self.trigger = make_trigger(cfg.controller)
        #: periodic MPC re-plans on the sample at the period: a sample a little early counts
        self.periodic = cfg.controller.trigger == "periodic"
        self._slack_s = PERIODIC_SLACK_S if self.periodic else 0.0
        #: each axis's newest report time (periodic MPC samples on it, not on plan arrivals)
        self._last_report_t: list[float | None] = [None, None, None]
        #: plans that arrived older than the plan the axis flies (periodic MPC behind a queue)
        self.stale_plans = 0
        self.full = cfg.vehicle_model == "full"
        self.evaluators: list[PlanEvaluator | None] = [None, None, None]
        #: axes whose report the planner has not answered, and that report
        self.awaiting: dict[int, EventReport] = {}
        # the paper's terminal mode, to hold the target with when the planner is silent
        self._hold = [
            dual_mode_triple_integrator(cfg.controller, jerk)[0].solver(MODE_LQR, MODE_LQR)
            for jerk in cfg.max_jerk_m_s3
        ]
        self._planner_timeout_s = cfg.planner_timeout_s
        #: plans made here because the planner did not answer (the outage's record)
        self.local_holds: list[tuple[float, int]] = []  # (vehicle time, axis)
        self._launch: list[QuinticReference] | None = None
        #: the vehicle time the launch hands over to the next leg's plans, asked for ahead
        self._handover_t: float | None = None
        #: |p - p*| over the axes at the newest checked sample (m), what the divergence
        #: failsafe sees, and its largest in each leg flown (take-off, launch, scenario)
        self.divergence_m = 0.0
        self.max_divergence: dict[str, float] = {}
        #: the leg being flown (a key of max_divergence)
        self.leg = "scenario"
        #: the launch's end state (rows p, v, a; NED) and how often it was flown again from
        #: the measured state (the launch's feedback)
        self._launch_end: np.ndarray | None = None
        self.launch_corrections = 0
        self._delta, self._weights = cfg.controller.delta, cfg.controller.trigger_weights
        #: the sample's acceleration is the reference's (else the thrust model's)
        self._commanded = cfg.plan_acceleration == "commanded"
        #: the plan link's round trip, predicted over (:mod:`etmav.companion.plan_delay`)
        self.delay = PlanLinkDelay(0.5 * cfg.planner_timeout_s)
        #: plans that arrived before their start (their report's horizon), in the order of
        #: their starts (periodic MPC may have several): each takes over at its start
        self.pending: list[list[PlanEvaluator]] = [[], [], []]
        #: each axis's reports on their way: (the plan start asked for, when it went out);
        #: the oldest one's send time is the round trip's start
        self._in_flight: dict[int, deque[tuple[float, float]]] = {}
        #: the current leg's end (vehicle time) and a sample's period: no report near it
        self._until = math.inf
        self._sample_s = 1.0 / cfg.setpoint_rate_hz

    # -- plans in -------------------------------------------------------------------------------
    def request_plans(
        self,
        link: PlanLink,
        t: float,
        x: np.ndarray,
        committed: Commitment = NOTHING_COMMITTED,
        *,
        until: float = math.inf,
    ) -> None:
        """Ask for the first plans of a leg from the state ``x`` (3 axes x (p, v, a)), hovering
        until they act (the state predicted over the horizon as a hover flies it); after a
        launch whose handover was planned (:meth:`plan_handover`) the leg flies those plans.
        ``until``: the leg's end (vehicle time): the trigger asks for no plan that would start
        after it or whose answer would come after its last sample (and find nobody listening).
        """
        self._until = until
        handover = self._handover_t is not None
        x = self._as_sampled(x, self.reference(t))
        self._launch = self._handover_t = None
        self.divergence_m = 0.0
        if handover:
            return
        self.pending = [[], [], []]
        ahead = self._horizon_s(committed)
        for axis in range(3):
            xp = carried(x[axis], ahead, committed.acc_decay_1_s[axis]) if ahead else x[axis]
            self._send(link, axis, _report(0, t + ahead, xp, START), t)

    def _as_sampled(self, x: np.ndarray, refs: Sequence[Reference]) -> np.ndarray:
        """The state (3 axes x (p, v, a)) the trigger compares and a report carries, of the
        sample ``x`` while ``refs`` (per axis (p, v, a, jerk)) is flown: its a the reference's
        (``plan_acceleration: commanded``) or the sample's own."""
        if not self._commanded:
            return x
        out = np.array(x, dtype=float)
        out[:, 2] = [float(r[2]) for r in refs]
        return out

    def _axis_sampled(self, x: np.ndarray, ev: PlanEvaluator, t: float) -> np.ndarray:
        """One axis's (p, v, a) of :meth:`_as_sampled`, along the plan ``ev`` at time ``t``."""
        if not self._commanded:
            return x
        return np.array([float(x[0]), float(x[1]), ev.at(t)[2]])

    def _horizon_s(self, committed: Commitment) -> float:
        """How far past a sample its plan can act: the setpoints' commitment and the plan
        link's round trip."""
        return committed.ahead_s + self.delay.horizon_s

    def _send(self, link: PlanLink, axis: int, report: EventReport, sent_at: float) -> None:
        link.send_report(axis, report)
        self.awaiting.setdefault(axis, report)  # the oldest unanswered: the outage's start
        self._in_flight.setdefault(axis, deque(maxlen=IN_FLIGHT_MAX)).append((report.t, sent_at))
        self._last_report_t[axis] = sent_at

    def _answered(self, axis: int, t0: float) -> float | None:
        """The send time of the report the plan starting at ``t0`` answers (None: not one
        of ours, e.g. a duplicate); older reports still on their way were lost."""
        q = self._in_flight.get(axis)
        while q:
            t, sent = q[0]
            if t > t0 + MATCH_S:
                return None
            q.popleft()
            if abs(t - t0) <= MATCH_S:
                return sent
        return None

    def _oldest_sent(self, axis: int, default: float) -> float:
        q = self._in_flight.get(axis)
        return q[0][1] if q else default

    def _report_ahead(
        self,
        axis: int,
        ev: PlanEvaluator,
        t: float,
        x: np.ndarray,
        reason: str,
        committed: Commitment,
    ) -> EventReport:
        """The report of the axis's state ``x`` sampled at ``t``: at the horizon's end and the
        state predicted there along the plan ``ev`` flown until then."""
        ahead = self._horizon_s(committed)
        if ahead <= 0.0:
            return _report(ev.plan.seq, t, x, reason)
        k = committed.acc_decay_1_s[axis]
        xs = [float(v) for v in x]
        return _report(
            ev.plan.seq, t + ahead, state_ahead(xs, ev.at(t), ev.at(t + ahead), ahead, k), reason
        )

    def accept(self, link: PlanLink, t: float | None = None) -> list[Answered]:
        """Take every plan that arrived by vehicle time ``t`` (None: unknown, and no round trip
        is measured): what each answered (the events, for the record). An axis's first plan
        acts at once; a later one that starts after ``t`` (or with ``t`` unknown) acts from
        its start on (:meth:`take_due`), the old plan until then."""
        out = []
        for axis, plan in link.plans_for_executor():
            old, queue = self.evaluators[axis], self.pending[axis]
            newest = queue[-1] if queue else old
            if newest is not None and plan.t0 < newest.t0:
                self.stale_plans += 1  # overtaken by a newer plan (or the axis's own hold)
                continue
            sent = self._answered(axis, plan.t0)
            if t is not None and sent is not None:
                self.delay.observe(t - sent)
            report = self.awaiting.pop(axis, None)
            if old is not None and (t is None or plan.t0 > t):  # (None: due at its t0)
                if queue and queue[-1].t0 == plan.t0:
                    queue[-1] = PlanEvaluator(plan)  # the same start again (a duplicate)
                elif len(queue) >= IN_FLIGHT_MAX:
                    self.stale_plans += 1  # more waiting than can ever be on their way
                    continue
                else:
                    queue.append(PlanEvaluator(plan))
            else:
                queue.clear()
                self.evaluators[axis] = PlanEvaluator(plan)
            if report is not None:
                out.append(Answered(axis, report, 0 if old is None else old.plan.q, plan))
        return out

    def take_due(self, t: float) -> None:
        """Plans that arrived ahead of their start take over once it has come (vehicle time)."""
        for axis, queue in enumerate(self.pending):
            while queue and t >= queue[0].t0:
                self.evaluators[axis] = queue.pop(0)

    def launch(
        self,
        st: StateSample,
        end: tuple[tuple[float, float, float], ...],
        t0: float,
        duration_s: float,
    ) -> None:
        """Follow quintics from the state ``st`` to ``end`` (rows p, v, a; NED, absolute) over
        ``duration_s`` from vehicle time ``t0``, instead of plans, until the next leg."""
        start = np.vstack([st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2])
        goal = np.asarray(end, dtype=float)
        self.leg = "launch"
        self._launch_end = goal
        self._launch = [QuinticReference(t0, duration_s, start[:, i], goal[:, i]) for i in range(3)]

    def _correct_launch(self, st: StateSample) -> None:
        """The launch's feedback: when the measured state has strayed from the quintic by the
        send-on-delta threshold on an axis (the trigger's own norm), the rest of the launch is
        flown along new quintics from the measured state to the same end state at the same
        end time (no plan link involved: the quintics are made here). Not within
        ``LAUNCH_MIN_LEFT_S`` of the end, where a new quintic would ask for more than the
        error is worth."""
        assert self._launch is not None and self._launch_end is not None
        q = self._launch[0]
        end_t = q.t0 + q.duration_s
        left = end_t - st.t_s
        if left < LAUNCH_MIN_LEFT_S:
            return
        ref = self._launch_reference(st.t_s)
        now = np.vstack([st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2])
        if self._commanded:
            now[2] = [float(r[2]) for r in ref]
        strayed = any(
            float(weighted_error(now[:, i], np.array(ref[i][:3]), self._weights)) >= self._delta
            for i in range(3)
        )
        if strayed:
            goal = self._launch_end
            self._launch = [QuinticReference(st.t_s, left, now[:, i], goal[:, i]) for i in range(3)]
            self.launch_corrections += 1

    def plan_handover(
        self,
        link: PlanLink,
        end: tuple[tuple[float, float, float], ...],
        target_ned_m: Sequence[float],
        now: float,
    ) -> None:
        """During a launch, at vehicle time ``now``: ask for the next leg's first plans from the
        state the launch ends in (``end``: rows p, v, a, NED; the plans relative to
        ``target_ned_m``) at its end, so that the setpoints' leads look into those plans before
        it (not into a launch that has ended, jerk 0: the vehicle took the first plan's jerk a
        lead late, an acceleration error of lead x jerk and a send-on-delta event at once).
        The leg's :meth:`request_plans` then starts with them."""
        assert self._launch is not None
        t = self._launch[0].t0 + self._launch[0].duration_s
        self._handover_t = t
        for axis in range(3):
            x = np.array([end[0][axis] - target_ned_m[axis], end[1][axis], end[2][axis]])
            self._send(link, axis, _report(0, t, x, START), now)

    def cancel_handover(self) -> None:
        """The stream stopped (the autopilot went away): a leg that starts after it starts from
        the state then, not with plans asked for from where the launch would have ended."""
        self._handover_t = None

    @property
    def launching(self) -> bool:
        return self._launch is not None

    @property
    def has_plans(self) -> bool:
        return all(ev is not None for ev in self.evaluators)

    def modes(self) -> tuple[int, int, int]:
        """The current mode q of each axis (0: no plan, or launching)."""
        if self._launch is not None:
            return (0, 0, 0)
        q = [0 if ev is None else ev.plan.q for ev in self.evaluators]
        return (q[0], q[1], q[2])

    @property
    def max_divergence_m(self) -> float:
        """The largest divergence the failsafe saw, over every leg flown."""
        return max(self.max_divergence.values(), default=0.0)

    # -- reference out --------------------------------------------------------------------------
    def reference(self, t: float) -> list[Reference]:
        """(p, v, a, jerk) of each axis at vehicle time t (hover before the first plan)."""
        if self._launch is not None and (self._handover_t is None or t < self._handover_t):
            return self._launch_reference(t)
        out = []  # each axis flies the newest pending plan that has started, else its current
        for queue, ev in zip(self.pending, self.evaluators, strict=True):
            flown = ev
            for pending in queue:
                if t < pending.t0:
                    break
                flown = pending
            if flown is None:
                return list(HOVER)
            out.append(flown.at(t))
        return out

    def _launch_reference(self, t: float) -> list[Reference]:
        assert self._launch is not None
        return [q.at(t) for q in self._launch]

    # -- the trigger ----------------------------------------------------------------------------
    def check(
        self, st: StateSample, link: PlanLink, committed: Commitment = NOTHING_COMMITTED
    ) -> int:
        """Evaluate the trigger on a state sample; reports go on ``link``. Returns how many.
        Also measures the divergence from the reference (plans or launch). ``committed``: how
        far past the sample the setpoints already sent fly the current plans."""
        self.take_due(st.t_s)
        if self._launch is not None or self.has_plans:  # (a launch: absolute, its own)
            ref = self._launch_reference(st.t_s) if self._launch else self.reference(st.t_s)
            self.divergence_m = math.sqrt(
                sum((float(st.x[i, 0]) - ref[i][0]) ** 2 for i in range(3))
            )
            leg = self.leg
            self.max_divergence[leg] = max(self.max_divergence.get(leg, 0.0), self.divergence_m)
        if self._launch is not None:
            self._correct_launch(st)
            return 0
        if not self.has_plans:
            return 0
        if st.t_s + self._horizon_s(committed) + self._sample_s >= self._until:
            return 0
        if self.full:
            return self._check_full(st, link, committed)
        sent = 0
        for axis in range(3):
            ev = self.evaluators[axis]
            assert ev is not None
            if axis in self.awaiting:
                ev = self._hold_if_silent(axis, ev, st)
            if (axis in self.awaiting or self.pending[axis]) and not self.periodic:
                continue  # one report per axis in flight, its plan not yet flown
            p, v, a, _ = ev.at(st.t_s)
            x = self._axis_sampled(st.x[axis], ev, st.t_s)
            tau = st.t_s - self._sampled_at(axis, ev) + self._slack_s
            reason = self.trigger.check(tau, ev.eta, x, np.array([p, v, a]))
            if reason is not None:
                report = self._report_ahead(axis, ev, st.t_s, x, reason, committed)
                self._send(link, axis, report, st.t_s)
                sent += 1
        return sent

    def _sampled_at(self, axis: int, ev: PlanEvaluator) -> float:
        """τ's origin: the plan's start (event-triggered); periodic: the axis's last report, or
        the start of the axis's own hold if later (the sampler's clock, not the plans')."""
        last = self._last_report_t[axis]
        if not self.periodic or last is None:
            return ev.t0
        return last if ev.plan.seq > 0 else max(last, ev.t0)

    def _hold_if_silent(self, axis: int, ev: PlanEvaluator, st: StateSample) -> PlanEvaluator:
        """A report the planner has not answered for ``session.planner_timeout_s``: fly the
        current plan to its end, then hold the target with the LQR law (the paper's terminal
        mode) from the state now; the next trigger asks the planner again. The axis's plan."""
        silent = st.t_s - self._oldest_sent(axis, st.t_s) > self._planner_timeout_s
        if not silent or st.t_s - ev.t0 < ev.eta:
            return ev
        x = self._axis_sampled(st.x[axis], ev, st.t_s)
        trajectory = self._hold[axis].solve(np.array([float(x[0]), float(x[1]), float(x[2])]))
        local = Plan(-(len(self.local_holds) + 1), float(st.t_s), MODE_LQR, MODE_LQR, trajectory)
        self.evaluators[axis] = hold = PlanEvaluator(local)
        self.awaiting.pop(axis)
        self._in_flight.pop(axis, None)
        self.local_holds.append((float(st.t_s), axis))
        return hold

    def _check_full(self, st: StateSample, link: PlanLink, committed: Commitment) -> int:
        """The 9-state trigger: the weighted error over all axes, the earliest timer."""
        if self.awaiting or any(self.pending):
            return 0
        reason = None
        err2 = 0.0
        w = self.trigger.weights or (1.0, 1.0, 1.0)
        evs = [ev for ev in self.evaluators if ev is not None]
        xs = [self._axis_sampled(st.x[axis], ev, st.t_s) for axis, ev in enumerate(evs)]
        for axis, ev in enumerate(evs):
            if self.trigger.timer_function(st.t_s - ev.t0 + self._slack_s, ev.eta) >= 0:
                reason = TIMER
            ref = ev.at(st.t_s)
            err2 += sum(w[k] * (float(xs[axis][k]) - ref[k]) ** 2 for k in range(3))
        delta = isinstance(self.trigger, Trigger) and math.sqrt(err2) >= self.trigger.delta
        if reason is None and delta:
            reason = DELTA
        if reason is None:
            return 0
        for axis, ev in enumerate(evs):
            report = self._report_ahead(axis, ev, st.t_s, xs[axis], reason, committed)
            self._send(link, axis, report, st.t_s)
        return 3
