"""Configuration as frozen dataclasses, read strictly from YAML (see :mod:`etmav.core.config_reader`).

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

from etmav.control.controller import JUMP_RULES, ControllerConfig, dual_mode_triple_integrator
from etmav.core.config_reader import Reader
from etmav.core.defaults import resolve
from etmav.core.errors import AssumptionError

__all__ = ["ControllerConfig", "PaperConfig", "load_paper", "read_controller", "read_paper"]


def read_controller(r: Reader) -> ControllerConfig:
    """The ``controller`` mapping (already a Reader) into a ControllerConfig, every rule checked."""
    d = ControllerConfig()
    q = r.matrix("Q", (3, 3), [list(row) for row in d.Q])
    if not np.allclose(q, q.T):
        raise r.error("Q", "must be symmetric")
    if np.min(np.linalg.eigvalsh(q)) < 0:
        raise r.error("Q", "must be positive semidefinite")
    R = r.float("R", d.R, gt=0)
    eps_bar = r.float("eps_bar", d.eps_bar, gt=0)
    eps = r.float("eps", d.eps, gt=0)
    if not eps < eps_bar:
        raise r.error("eps", f"must be < eps_bar = {eps_bar:g} (so U1 ∪ U2 covers R³), got {eps:g}")
    weights = None
    if r.has("trigger_weights"):
        weights = r.vector("trigger_weights", 3, gt=0)
    return ControllerConfig(
        Q=tuple(tuple(float(v) for v in row) for row in q),
        R=R,
        eps_bar=eps_bar,
        eps=eps,
        delta=r.float("delta", d.delta, gt=0),
        tau_bar=r.float("tau_bar", d.tau_bar, gt=0),
        timer_margin_s=r.float("timer_margin_s", d.timer_margin_s, ge=0),
        jump_rule=r.str("jump_rule", d.jump_rule, choices=JUMP_RULES),
        seed=r.int("seed", d.seed, ge=0),
        trigger_weights=weights,  # type: ignore[arg-type]
    )


def check_controller(
    cfg: ControllerConfig, max_jerk: float, controller: Reader, jerk_reader: Reader, jerk_key: str
) -> None:
    """Build the controller once so that a parameter breaking the paper's conditions is a
    ConfigError at its YAML path (``controller.delta``, ``plant.max_jerk``) rather than later."""
    try:
        dual_mode_triple_integrator(cfg, max_jerk)
    except AssumptionError as exc:
        if exc.param == "max_jerk":
            raise jerk_reader.error(jerk_key, str(exc)) from None
        raise controller.error(exc.param or "", str(exc)) from None


@dataclass(frozen=True)
class PaperConfig:
    """The figure-1 scenario: triple integrator, dual-mode MPC, input-matched sinusoid."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    max_jerk: float = 1.0
    x0: tuple[float, float, float] = (-0.2949, 0.1868, 0.1704)
    rhos: tuple[float, ...] = (0.0, 0.01, 0.1)
    disturbance_rad_s: float = 0.2 * math.pi
    horizon_s: float = 10.0


_TI_A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]
_TI_B = [[0.0], [0.0], [1.0]]


def read_paper(r: Reader) -> PaperConfig:
    d = PaperConfig()
    plant = r.sub("plant", optional=True)
    A = plant.matrix("A", (3, 3), _TI_A)
    B = plant.matrix("B", (3, 1), _TI_B)
    if not np.array_equal(A, np.asarray(_TI_A)):
        raise plant.error("A", f"must be the triple integrator's {_TI_A} (the minimum-time mode)")
    if not np.array_equal(B, np.asarray(_TI_B)):
        raise plant.error("B", f"must be the triple integrator's {_TI_B} (the minimum-time mode)")
    max_jerk = plant.float("max_jerk", d.max_jerk, gt=0)
    ctl_reader = r.sub("controller", optional=True)
    controller = read_controller(ctl_reader)
    check_controller(controller, max_jerk, ctl_reader, plant, "max_jerk")
    sc = r.sub("scenario", optional=True)
    x0 = sc.vector("x0", 3, list(d.x0))
    rhos = sc.floats("rho", list(d.rhos), ge=0)
    if not rhos:
        raise sc.error("rho", "must list at least one disturbance amplitude")
    cfg = PaperConfig(
        controller=controller,
        max_jerk=max_jerk,
        x0=x0,  # type: ignore[arg-type]
        rhos=rhos,
        disturbance_rad_s=sc.float("disturbance_rad_s", d.disturbance_rad_s, ge=0),
        horizon_s=sc.float("horizon_s", d.horizon_s, gt=0),
    )
    r.done()
    return cfg


def load_paper(config: str | Path) -> PaperConfig:
    """The figure-1 config from a file or a default by name (``paper``)."""
    return read_paper(resolve(config).reader())
