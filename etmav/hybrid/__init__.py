"""Hybrid systems (layer 1, pure): HyEQ simulation with exact event location, and the closed loop
(10) of the paper built on it."""
