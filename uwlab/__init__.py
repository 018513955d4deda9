"""uwlab: simulate, calibrate and restore underwater images with a single-scattering model."""

__version__ = "0.1.0"
