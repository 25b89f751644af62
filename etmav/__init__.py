"""etmav: event-triggered multi-mode MPC for multirotors (Casau et al.), flown over MAVLink.

Layers (imports point downward only):

1. pure mathematics: :mod:`etmav.mintime`, :mod:`etmav.lqr`, :mod:`etmav.modes`,
   :mod:`etmav.trigger`, :mod:`etmav.controller`, :mod:`etmav.hybrid`, :mod:`etmav.flatness`;
2. plumbing: :mod:`etmav.clock`, :mod:`etmav.configio`, :mod:`etmav.config`, :mod:`etmav.errors`;
3. I/O: MAVLink links, the PX4 session, the companion daemon;
4. tools: :mod:`etmav.cli`, analysis and plots.
"""

__version__ = "0.1.0"
