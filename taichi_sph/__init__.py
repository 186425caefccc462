"""taichi_sph: WCSPH and PCISPH fluid simulation on Taichi, in SI units."""

__version__ = "0.1.0"
