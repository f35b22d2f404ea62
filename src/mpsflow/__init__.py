"""mpsflow: Moving Particle Semi-implicit simulation of incompressible free-surface flow."""

__version__ = "0.1.0"
