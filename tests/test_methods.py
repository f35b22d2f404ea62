"""The method layer: registries, components with their own options, plugins, and a step
that dispatches on components (equations.md sections 7-9 and 15)."""

from __future__ import annotations

import ast
import dataclasses
import importlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import mpsflow.integrator
from mpsflow.cases import case_config
from mpsflow.cli import main
from mpsflow.config import ConfigError, option_reference
from mpsflow.methods import REGISTRIES, SOURCE_TERMS, numerics_options
from mpsflow.methods.sources import SourceTerm
from mpsflow.pressure import SOLVERS
from mpsflow.registry import Registry
from mpsflow.simulation import Simulation

SMALL = {"particles.spacing": 0.02, "time.dt_fixed": 5e-4}


def registered(registry: Registry, module: str, name: str) -> Iterator[type]:
    """Class ``name`` of the tests/plugins module ``module``, registered for one test."""
    cls = getattr(importlib.import_module(f"plugins.{module}"), name)
    if cls.name not in registry:  # a module registers its class when first imported
        registry.register(cls)
    yield cls
    registry.remove(cls.name)


@pytest.fixture
def example_source() -> Iterator[type]:
    """The example source term of tests/plugins/example_source.py."""
    yield from registered(SOURCE_TERMS, "example_source", "DiagonalDDAF")


@pytest.fixture
def example_solver() -> Iterator[type]:
    """The example linear solver of tests/plugins/example_solver.py."""
    yield from registered(SOLVERS, "example_solver", "DenseSolve")


def run_steps(overrides: dict, steps: int, case: str = "hydrostatic") -> Simulation:
    sim = Simulation(case_config(case, {**SMALL, **overrides}))
    for _ in range(steps):
        sim.step()
    return sim


def test_every_registered_component_names_itself_and_its_source() -> None:
    for registry in REGISTRIES:
        assert len(registry) > 0
        for name, cls in registry.items():
            assert cls.name == name and cls.description and cls.citation
            for _, opt in cls.options():
                assert opt.unit and opt.description


def test_a_registry_refuses_incomplete_or_twice_registered_components() -> None:
    registry: Registry = Registry("widget", "numerics.widget")

    @dataclasses.dataclass(frozen=True)
    class Nameless(SourceTerm):
        description = "x"
        citation = "y"

    with pytest.raises(TypeError, match="needs a class attribute 'name'"):
        registry.register(Nameless)

    class Uncited(SourceTerm):
        name = "uncited"
        description = "x"

    with pytest.raises(TypeError, match="'citation'"):
        registry.register(Uncited)
    registry.register(SOURCE_TERMS["ddaf"])
    with pytest.raises(ValueError, match="widget 'ddaf' registered twice"):
        registry.register(SOURCE_TERMS["ddaf"])
    with pytest.raises(ValueError, match=r"numerics.widget = 'daf': unknown widget "
                       r"\(did you mean 'ddaf'\?\); allowed: ddaf"):
        registry["daf"]


def test_component_names_are_checked_by_their_registries() -> None:
    for key, wrong, message in [
            ("numerics.source", "ddf", "unknown source term (did you mean 'ddaf'?)"),
            ("numerics.laplacian", "sphh", "unknown Laplacian (did you mean 'sph'?)"),
            ("numerics.density_model", "sum", "unknown density model"),
            ("numerics.gradient", "cmpss", "unknown pressure gradient"),
            ("numerics.collision", "soft", "unknown collision model"),
            ("solver.method", "gmres", "unknown linear solver"),
            ("solver.preconditioner", "ilu", "unknown preconditioner; allowed: jacobi, ic,")]:
        with pytest.raises(ConfigError) as err:
            case_config("hydrostatic", {key: wrong})
        assert str(err.value).startswith(f"{key} = {wrong!r}: {message}")
        assert "\n" not in str(err.value)


def test_component_options_are_configuration_keys() -> None:
    options = numerics_options()
    assert {"eta", "collision_distance", "restitution", "pnd_relaxation"} <= set(options)
    config = case_config("hydrostatic", {"numerics.pnd_relaxation": 0.5})
    assert config.numerics.pnd_relaxation == 0.5 and config.numerics.restitution == 0.2
    keys = {key for key, _, _ in option_reference()}
    assert {f"numerics.{key}" for key in options} <= keys
    with pytest.raises(ConfigError, match=r"^numerics.pnd_relaxation = 0: Input should be "
                       r"greater than 0$"):
        case_config("hydrostatic", {"numerics.pnd_relaxation": 0})
    with pytest.raises(ConfigError, match=r"^numerics.eta = inf: Input should be a finite"):
        case_config("hydrostatic", {"numerics.eta": float("inf")})
    with pytest.raises(ConfigError, match=r"^unknown key 'numerics.restitutoin'; did you "
                       r"mean 'numerics.restitution'\?$"):
        case_config("hydrostatic", {"numerics.restitutoin": 0.3})


def test_the_scheme_holds_components_built_with_their_options() -> None:
    sim = Simulation(case_config("dam-break", {"particles.spacing": 0.02,
                                               "numerics.source": "pnd",
                                               "numerics.laplacian": "sph",
                                               "numerics.pnd_relaxation": 0.4,
                                               "numerics.collision_distance": 0.4}))
    scheme, l0 = sim.scheme, 0.02
    assert scheme.source.name == "pnd" and scheme.source.relaxation == 0.4
    assert scheme.collision is not None and scheme.collision.distance == pytest.approx(0.4 * l0)
    assert scheme.laplacian.eta == pytest.approx(0.1 * scheme.lattice.h)
    assert scheme.radius == pytest.approx(2.0 * 1.3 * l0 if scheme.viscosity == 0.0
                                          else 4.0 * l0)
    off = Simulation(case_config("dam-break", {"particles.spacing": 0.02,
                                               "numerics.collision": False}))
    assert off.scheme.collision is None


def test_the_step_compares_no_names() -> None:
    # advance dispatches on components: no string constant is compared in the module
    tree = ast.parse(Path(mpsflow.integrator.__file__).read_text())
    compared = [node.lineno for node in ast.walk(tree) if isinstance(node, ast.Compare)
                and any(isinstance(c, ast.Constant) and isinstance(c.value, str)
                        for c in [node.left, *node.comparators])]
    assert compared == []


def test_a_plugin_source_term_with_its_own_option(example_source) -> None:
    # one file, one decorated class: listed, configurable, validated and run
    result = CliRunner().invoke(main, ["cases"])
    assert result.exit_code == 0
    assert "example-diagonal-ddaf" in result.output
    assert "numerics.example_diagonal = 0.0 (1/m^2)" in result.output
    with pytest.raises(ConfigError, match=r"^numerics.example_diagonal = -1: Input should be "
                       r"greater than or equal to 0$"):
        case_config("hydrostatic", {"numerics.source": "example-diagonal-ddaf",
                                    "numerics.example_diagonal": -1})
    # kappa = 0: the same PPE as DDAF, bit for bit
    plain = run_steps({"numerics.source": "ddaf"}, 8)
    zero = run_steps({"numerics.source": "example-diagonal-ddaf"}, 8)
    np.testing.assert_array_equal(zero.state.pressure, plain.state.pressure)
    # kappa > 0: each row's diagonal grows, so the same source gives lower pressures
    # (an M-matrix with a larger diagonal has a smaller, still non-negative inverse)
    stiff = run_steps({"numerics.source": "example-diagonal-ddaf",
                       "numerics.example_diagonal": 1e4}, 8)
    fluid = stiff.state.kind == 0
    assert stiff.state.pressure[fluid].mean() < 0.99 * plain.state.pressure[fluid].mean()


def test_a_plugin_linear_solver(example_solver) -> None:
    dense = run_steps({"solver.method": "example-dense", "solver.preconditioner": "none"}, 5)
    direct = run_steps({"solver.method": "direct", "solver.preconditioner": "none"}, 5)
    np.testing.assert_allclose(dense.state.pressure, direct.state.pressure, rtol=1e-9,
                               atol=1e-9 * direct.state.pressure.max())
