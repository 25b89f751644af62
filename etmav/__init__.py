"""etmav: event-triggered multi-mode MPC for multirotors (Casau et al.), flown over MAVLink.

Subpackages by layer (imports point downward only; import-linter contracts in pyproject.toml):

1. pure mathematics, no I/O and no clock: :mod:`etmav.control` (minimum time, LQR, modes, OCP,
   triggers, planner, executor), :mod:`etmav.hybrid` (HyEQ simulation, the closed loop (10)),
   :mod:`etmav.vehicle` (input transformation (15), state estimation);
2. plumbing: :mod:`etmav.core` (errors, clock, config reading and schemas, default configs);
3. I/O: :mod:`etmav.mav` (the MAVLink wire format, links, the PX4 session, tlogs) and
   :mod:`etmav.companion` (the offboard daemon);
4. tools: :mod:`etmav.tools` (the ``etmav`` command, reports, plots).
"""

__version__ = "0.1.0"
