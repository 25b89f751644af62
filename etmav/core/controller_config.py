"""The controller's and the paper's configuration, read strictly from YAML (see
:mod:`etmav.core.config_reader`).

``controller:`` (shared by every scenario):

=================  =====================================================  ==================
key                meaning                                                default (paper)
=================  =====================================================  ==================
Q                  LQR state weight, 3x3 symmetric PSD                     diag(1, 1e-2, 1e-4)
R                  LQR input weight, > 0                                   1.0
eps_bar            U2 = {xᵀPx < eps_bar}                                   0.1
eps                U1 = {xᵀPx > eps}, 0 < eps < eps_bar                    0.05
delta              send-on-delta threshold δ on |x − x*(τ)|                0.05
tau_bar            timer of the LQR mode τ̄ [s]                             1.0
timer_margin_s     min-time timer fires this long before the arc ends      1e-4
jump_rule          ``deterministic`` or ``random`` (seeded)                deterministic
seed               seed of the random jump rule                            0
trigger_weights    weights of the trigger's norm, 3 numbers > 0            [1, 1, 1]
=================  =====================================================  ==================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from etmav.control.controller import ControllerConfig, dual_mode_triple_integrator
from etmav.core.config_reader import Reader
from etmav.core.defaults import resolve
from etmav.core.errors import ParameterError, check_number

__all__ = ["ControllerConfig", "PaperConfig", "load_paper", "read_controller", "read_paper"]


#: ControllerConfig's fields by YAML key (the same names)
CONTROLLER_KEYS = (
    "Q",
    "R",
    "eps_bar",
    "eps",
    "delta",
    "tau_bar",
    "timer_margin_s",
    "jump_rule",
    "seed",
    "trigger_weights",
    "trigger",
    "period_s",
)


def controller_paths(r: Reader) -> dict[str, tuple[Reader, str]]:
    """Where each ControllerConfig field sits in the ``controller`` mapping ``r``."""
    return {k: (r, k) for k in CONTROLLER_KEYS}


def read_controller(r: Reader) -> ControllerConfig:
    """The ``controller`` mapping (already a Reader) into a ControllerConfig; its rules are the
    dataclass's own. The paper's conditions, which need the plant's max jerk, are checked by
    whatever holds both (:class:`PaperConfig`, the daemon's config)."""
    d = ControllerConfig()
    weights = r.vector("trigger_weights", 3) if r.has("trigger_weights") else None
    with r.rules(controller_paths(r)):
        cfg = ControllerConfig(
            Q=tuple(tuple(float(v) for v in row) for row in r.matrix("Q", (3, 3), d.Q)),
            R=r.float("R", d.R),
            eps_bar=r.float("eps_bar", d.eps_bar),
            eps=r.float("eps", d.eps),
            delta=r.float("delta", d.delta),
            tau_bar=r.float("tau_bar", d.tau_bar),
            timer_margin_s=r.float("timer_margin_s", d.timer_margin_s),
            jump_rule=r.str("jump_rule", d.jump_rule),
            seed=r.int("seed", d.seed),
            trigger_weights=(weights[0], weights[1], weights[2]) if weights else None,
            trigger=r.str("trigger", d.trigger),
            period_s=r.float("period_s", d.period_s),
        )
    return cfg


@dataclass(frozen=True)
class PaperConfig:
    """The figure-1 scenario: triple integrator, dual-mode MPC, input-matched sinusoid."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    max_jerk: float = 1.0
    x0: tuple[float, float, float] = (-0.2949, 0.1868, 0.1704)
    rhos: tuple[float, ...] = (0.0, 0.01, 0.1)
    disturbance_rad_s: float = 0.2 * math.pi
    horizon_s: float = 10.0

    def __post_init__(self) -> None:
        check_number("max_jerk", self.max_jerk, gt=0)
        if len(self.x0) != 3:
            raise ParameterError("x0", f"must be 3 numbers, got {self.x0!r}")
        for i, v in enumerate(self.x0):
            check_number(f"x0[{i}]", v)
        if not self.rhos:
            raise ParameterError("rhos", "must list at least one disturbance amplitude")
        for i, rho in enumerate(self.rhos):
            check_number(f"rhos[{i}]", rho, ge=0)
        check_number("disturbance_rad_s", self.disturbance_rad_s, ge=0)
        check_number("horizon_s", self.horizon_s, gt=0)
        # the paper's conditions (LQR input bound, the δ-ball in M2) with this plant's max jerk
        dual_mode_triple_integrator(self.controller, self.max_jerk)


_TI_A = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
_TI_B = ((0.0,), (0.0,), (1.0,))


def read_paper(r: Reader) -> PaperConfig:
    d = PaperConfig()
    plant = r.sub("plant", optional=True)
    if not np.array_equal(plant.matrix("A", (3, 3), _TI_A), np.asarray(_TI_A)):
        raise plant.error("A", f"must be the triple integrator's {_TI_A} (the minimum-time mode)")
    if not np.array_equal(plant.matrix("B", (3, 1), _TI_B), np.asarray(_TI_B)):
        raise plant.error("B", f"must be the triple integrator's {_TI_B} (the minimum-time mode)")
    ctl = r.sub("controller", optional=True)
    controller = read_controller(ctl)
    sc = r.sub("scenario", optional=True)
    paths = {
        **controller_paths(ctl),
        "max_jerk": (plant, "max_jerk"),
        "x0": (sc, "x0"),
        "rhos": (sc, "rho"),
        "disturbance_rad_s": (sc, "disturbance_rad_s"),
        "horizon_s": (sc, "horizon_s"),
    }
    with r.rules(paths):
        x0 = sc.vector("x0", 3, d.x0)
        cfg = PaperConfig(
            controller=controller,
            max_jerk=plant.float("max_jerk", d.max_jerk),
            x0=(x0[0], x0[1], x0[2]),
            rhos=sc.floats("rho", d.rhos),
            disturbance_rad_s=sc.float("disturbance_rad_s", d.disturbance_rad_s),
            horizon_s=sc.float("horizon_s", d.horizon_s),
        )
    r.done()
    return cfg


def load_paper(config: str | Path) -> PaperConfig:
    """The figure-1 config from a file or a default by name (``paper``)."""
    return read_paper(resolve(config).reader())
