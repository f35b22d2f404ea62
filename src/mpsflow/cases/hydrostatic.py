"""Hydrostatic tank (the paper's first test, equations.md sections 11 and 15), and its 3D
counterpart: the same tank on a square base, WIDTH x WIDTH (issue 25)."""

from __future__ import annotations

from typing import Any

#: Water column width and height (m), from the paper.
WIDTH: float = 0.36
HEIGHT: float = 0.48
#: Side-wall height (m), inferred from the paper's particle counts (section 11).
WALL_HEIGHT: float = 0.6
#: Probe P on the centre line, 0.1 H above the floor (section 15).
PROBE_P: tuple[float, float] = (0.18, 0.048)
#: Probe P of the 3D tank, on its vertical centre line at the same height.
PROBE_P_3D: tuple[float, float, float] = (0.18, 0.18, 0.048)


def hydrostatic_config() -> dict[str, Any]:
    """Default configuration: l0 = 6 mm (5872 particles, the paper's base resolution), 1 s."""
    return {
        "name": "hydrostatic",
        "description": "water 0.36 m x 0.48 m at rest in a tank with 0.6 m side walls",
        "dimension": 2,
        "particles": {"spacing": 0.006},
        "fluid": [{"lower": [0.0, 0.0], "upper": [WIDTH, HEIGHT]}],
        "tank": {"lower": [0.0, 0.0], "upper": [WIDTH, WALL_HEIGHT],
                 "wall_layers": 2, "dummy_layers": 2},
        "probes": [{"name": "P", "position": list(PROBE_P)}],
        "time": {"end_time": 1.0},
        "output": {"frame_interval": 0.05, "probe_interval": 0.001},
    }


def hydrostatic_3d_config() -> dict[str, Any]:
    """Default configuration of the 3D tank: l0 = 20 mm (7776 fluid particles), 2 s."""
    return {
        "name": "hydrostatic-3d",
        "description": "water 0.36 m x 0.36 m x 0.48 m at rest in a box tank with 0.6 m walls",
        "dimension": 3,
        "particles": {"spacing": 0.02},
        "fluid": [{"lower": [0.0, 0.0, 0.0], "upper": [WIDTH, WIDTH, HEIGHT]}],
        "tank": {"lower": [0.0, 0.0, 0.0], "upper": [WIDTH, WIDTH, WALL_HEIGHT],
                 "wall_layers": 2, "dummy_layers": 2},
        "probes": [{"name": "P", "position": list(PROBE_P_3D)}],
        "time": {"end_time": 2.0},
        "output": {"frame_interval": 0.1, "probe_interval": 0.001},
    }


def exact_pressure(y: float, spacing: float, density: float = 1000.0,
                   gravity: float = 9.81) -> float:
    """rho g (H_top - y), with the Dirichlet row at H_top = H - l0/2 (section 15)."""
    return density * gravity * (HEIGHT - 0.5 * spacing - y)
