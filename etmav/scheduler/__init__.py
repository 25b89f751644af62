"""The plan link as a network (layer between the MAVLink plumbing and the daemon): the plan
link's MAVLink dialect and messages, the shared channel model, its scheduler and the accounting
of every message."""
