"""mpsflow: Moving Particle Semi-implicit simulation of incompressible free-surface flow."""

from . import compiled  # noqa: F401  (first: numba's cache stamp for every kernel below)

__version__ = "0.1.0"
