"""Application: the ``strider`` command, pipeline wiring, rendering, exports, synthetic data."""

__version__ = "0.1.0"
