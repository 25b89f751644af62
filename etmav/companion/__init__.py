"""The offboard companion daemon (layer 3): pure parts of one job each, and the thin shell
(:mod:`etmav.companion.daemon`) that owns the link, the session and the clock."""
