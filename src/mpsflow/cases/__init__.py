"""Built-in cases, each written with the same primitives a user's TOML file uses.

``CASES`` maps a case name to a :class:`CaseInfo`; :func:`case_config` gives the
validated default configuration of a case with optional overrides, and the
functions :func:`hydrostatic` and :func:`dam_break` build ready-to-run
:class:`~mpsflow.simulation.Simulation` objects::

    sim = mpsflow.cases.dam_break(source="sdaf", spacing=0.005)
    result = sim.run(end_time=1.0)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..config import CaseConfig, ConfigError, apply_overrides, validate_config
from ..simulation import Simulation
from .dam_break import dam_break_config
from .hydrostatic import hydrostatic_3d_config, hydrostatic_config
from .martin_moyce import martin_moyce_config
from .spheric_test2 import spheric_test2_config
from .zhou import zhou_config


@dataclass(frozen=True)
class CaseInfo:
    """A built-in case: its one-line description and its default configuration."""

    name: str
    description: str
    defaults: Callable[[], dict[str, Any]]


CASES: dict[str, CaseInfo] = {
    "hydrostatic": CaseInfo(
        "hydrostatic",
        "water 0.36 m x 0.48 m at rest in a tank; pressure at P against rho g h (paper Figs 2-6)",
        hydrostatic_config,
    ),
    "hydrostatic-3d": CaseInfo(
        "hydrostatic-3d",
        "the hydrostatic tank in 3D: water 0.36 x 0.36 x 0.48 m at rest; pressure at P",
        hydrostatic_3d_config,
    ),
    "dam-break": CaseInfo(
        "dam-break",
        "Hu & Kashiwagi dam break: 0.68 m x 0.12 m column, 1.18 m tank; pressure at A (Figs 8-10)",
        dam_break_config,
    ),
    "martin-moyce": CaseInfo(
        "martin-moyce",
        "Martin & Moyce / Koshizuka & Oka column collapse: L x 2L column, L = 0.146 m, 4L tank",
        martin_moyce_config,
    ),
    "zhou-1999": CaseInfo(
        "zhou-1999",
        "Zhou et al. (1999) dam break: 1.2 m x 0.6 m column, 3.22 m tank; wall pressure, heights",
        zhou_config,
    ),
    "spheric-test2": CaseInfo(
        "spheric-test2",
        "MARIN 3D dam break with a box obstacle (SPHERIC Test 2): heights H1-H4, pressures "
        "P1-P8",
        spheric_test2_config,
    ),
}


def _shortcuts(source: str | None, spacing: float | None, end_time: float | None,
               overrides: dict[str, Any] | None) -> dict[str, Any]:
    """``overrides`` with the named shortcuts on top (``source="bdaf", **PAPER_SCHEME``
    is BDAF in the paper's scheme)."""
    merged: dict[str, Any] = dict(overrides or {})
    if source is not None:
        merged["numerics.source"] = source
    if spacing is not None:
        merged["particles.spacing"] = spacing
    if end_time is not None:
        merged["time.end_time"] = end_time
    return merged


def case_config(name: str, overrides: list[str] | dict[str, Any] | None = None) -> CaseConfig:
    """The validated default configuration of built-in case ``name`` with overrides applied."""
    if name not in CASES:
        raise ConfigError(f"unknown case {name!r}; built-in cases: {', '.join(CASES)}")
    data = CASES[name].defaults()
    return validate_config(apply_overrides(data, overrides) if overrides else data)


def hydrostatic(source: str | None = None, spacing: float | None = None,
                end_time: float | None = None, **overrides: Any) -> Simulation:
    """The hydrostatic tank; keyword overrides use dotted keys with '__' for '.'."""
    extra = {k.replace("__", "."): v for k, v in overrides.items()}
    return Simulation(case_config("hydrostatic", _shortcuts(source, spacing, end_time, extra)))


def dam_break(source: str | None = None, spacing: float | None = None,
              end_time: float | None = None, **overrides: Any) -> Simulation:
    """The Hu & Kashiwagi dam break; keyword overrides use dotted keys with '__' for '.'."""
    extra = {k.replace("__", "."): v for k, v in overrides.items()}
    return Simulation(case_config("dam-break", _shortcuts(source, spacing, end_time, extra)))


__all__ = ["CASES", "CaseInfo", "case_config", "dam_break", "hydrostatic"]
