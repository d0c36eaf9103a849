"""NT-ARS end-of-line calibration station."""

__version__ = "0.1.0"
