"""psdse-gym: a Gymnasium benchmark for power-system dynamic state estimation."""

__version__ = "0.1.0"
