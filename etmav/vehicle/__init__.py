"""Multirotor mathematics (layer 1, pure): the input transformation (15) and the state estimate
from telemetry samples."""
