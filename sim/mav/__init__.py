"""The simulator's MAVLink side: a fast MAVLink 2 encoder, UDP links with stream scheduling, and the
per-vehicle endpoint that answers like PX4's mavlink module."""
