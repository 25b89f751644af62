"""The ``etmav`` command line (layer 4): sub-commands, reports and plots."""
