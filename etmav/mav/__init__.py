"""MAVLink plumbing of the companion daemon: links (UDP, serial), the .tlog recorder and the PX4
session (heartbeat, modes, arming, commands with retries). pymavlink is the codec."""
