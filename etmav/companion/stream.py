"""The setpoint stream: each SET_ATTITUDE_TARGET composed from the reference being flown (hover
before the controller runs) and the estimate, checked, turned into the message's values, and
booked once the shell has sent it: the counters, the composer's rate history, the pacer, the
thrust model's input and the trace. Pure: times and values in; the shell sends and reads the
clocks, so the send stays the first thing done with a sample (the latency-critical path)."""

from __future__ import annotations

import logging

from etmav.companion.executor import AxisExecutor, hover
from etmav.companion.flight import FlightStateMachine
from etmav.companion.pacer import StreamPacer
from etmav.companion.recorder import Recorder
from etmav.companion.setpoint import Composed, Rejected, SetpointCounters, wire_values
from etmav.companion.telemetry import VehicleTelemetry

log = logging.getLogger("etmav.companion.stream")


class SetpointStream:
    def __init__(
        self,
        telemetry: VehicleTelemetry,
        flight: FlightStateMachine,
        executor: AxisExecutor,
        pacer: StreamPacer,
        recorder: Recorder,
        counters: SetpointCounters,
        name: str,
    ) -> None:
        self.telemetry, self.flight, self.executor = telemetry, flight, executor
        self.pacer, self.recorder, self.counters, self.name = pacer, recorder, counters, name
        self._composed: tuple[Composed, float] | None = None

    def compose(
        self, vt: float, delay_s: float, target: tuple[int, int]
    ) -> tuple[float | int, ...] | None:
        """The values of the setpoint to send at vehicle time ``vt`` over a link whose round
        trip is ``delay_s``, to ``target`` (system, component); None if the one composed was
        rejected (counted and logged, never sent)."""
        tel = self.telemetry
        est, comp = tel.estimator, tel.composer
        assert est is not None and comp is not None
        est.set_control(self.flight.phase.controlled, tel.on_ground)
        res = comp.compose(
            self.executor.reference if self.flight.phase.controlled else hover,
            vt,
            est.attitude_t_s,
            est.rot_rows,
            tel.yaw_ref_rad,
            delay_s=delay_s,
            disturbance=est.disturbance,
        )
        if isinstance(res, Rejected):
            self.counters.on_rejected(res.reason)
            log.warning("%s: setpoint not sent: %s", self.name, res.reason)
            return None
        self._composed = (res, vt)
        return wire_values(res.setpoint, max(0, int(vt * 1000)), *target)

    def sent(self, now: float, nbytes: int, *, deadline: float | None = None) -> None:
        """The setpoint :meth:`compose` returned went out at local ``now`` (``nbytes`` on the
        wire), answering the timer's ``deadline`` if it was a timer send."""
        if self._composed is None:
            raise RuntimeError("no setpoint composed since the last one sent: nothing to book")
        (res, vt), self._composed = self._composed, None
        est, comp = self.telemetry.estimator, self.telemetry.composer
        assert est is not None and comp is not None
        sp = res.setpoint
        self.counters.on_sent(nbytes)
        comp.sent(vt, sp.rates_frd_rad_s)
        self.pacer.sent(now, est.newest_sample_t_s, deadline=deadline)
        est.on_thrust_command(sp.thrust_norm, res.acts_t_s)  # the thrust model's input then
        f = self.flight
        if f.phase.controlled:
            g = est.target_ned_m
            t = self.recorder.trace_time(vt, f.scenario_t0, f.launch_t0)
            goal = (float(g[0]), float(g[1]), float(g[2]))
            self.recorder.on_setpoint(res, t, self.executor.modes(), goal)
