"""sim: a MAVLink multirotor simulator that behaves like PX4 SITL on the wire.

It may use etmav's plumbing (clock, configio, errors) but never etmav's controller or models:
a plant that shares the controller's model makes closed-loop tests prove nothing.
"""
