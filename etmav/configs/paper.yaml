# Figure 1 of Casau et al.: the dual-mode event-triggered MPC on one triple integrator.
plant:
  A: [[0, 1, 0], [0, 0, 1], [0, 0, 0]]
  B: [[0], [0], [1]]
  max_jerk: 1.0                 # |u| <= max_jerk
controller:
  Q: [[1, 0, 0], [0, 1.0e-2, 0], [0, 0, 1.0e-4]]
  R: 1.0
  eps_bar: 0.1                  # U2 = {x'Px < eps_bar}
  eps: 0.05                     # U1 = {x'Px > eps}
  delta: 0.05                   # send-on-delta threshold on |x - x*(tau)|
  tau_bar: 1.0                  # LQR timer [s]
  timer_margin_s: 1.0e-4        # min-time timer fires this long before the arc ends (reference code)
  jump_rule: deterministic      # where U1 and U2 overlap: prefer the target mode (LQR)
scenario:
  x0: [-0.2949, 0.1868, 0.1704]
  rho: [0.0, 0.01, 0.1]         # u = u*(tau) + rho sin(w t)
  disturbance_rad_s: 0.6283185307179586   # w = 0.2 pi
  horizon_s: 10.0
