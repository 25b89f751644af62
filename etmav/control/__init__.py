"""The controller's mathematics (layer 1, pure: no I/O, no clock): minimum time, LQR, the mode
graph, the OCP solvers, the triggers, planner and executor, plan evaluation, the quintic launch."""
