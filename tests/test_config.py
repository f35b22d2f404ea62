"""Configuration parsing: defaults, overrides, and one-line rejections (hypothesis)."""

from __future__ import annotations

import tomllib

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpsflow.cases import CASES, case_config
from mpsflow.config import (
    CaseConfig,
    ConfigError,
    apply_overrides,
    parse_override,
    to_dict,
    validate_config,
)
from mpsflow.methods import numerics_options
from mpsflow.simulation import Simulation, spacing_for_count


def base() -> dict:
    return CASES["dam-break"].defaults()


def test_builtin_cases_validate_and_round_trip_through_toml() -> None:
    for name in CASES:
        config = case_config(name)
        text = tomli_w.dumps(to_dict(config))
        assert validate_config(tomllib.loads(text)) == config


def test_override_parsing() -> None:
    assert parse_override("time.end_time=0.5") == (["time", "end_time"], 0.5)
    assert parse_override("numerics.source=ddaf") == (["numerics", "source"], "ddaf")
    assert parse_override("fluid.0.upper=[0.5, 0.1]") == (["fluid", "0", "upper"], [0.5, 0.1])
    data = apply_overrides(base(), ["fluid.0.upper=[0.5, 0.1]", "particles.target_count=3000"])
    assert data["fluid"][0]["upper"] == [0.5, 0.1]
    assert data["particles"] == {"target_count": 3000}
    with pytest.raises(ConfigError):
        parse_override("no-equals-sign")


def test_target_count_gives_the_closest_spacing() -> None:
    config = validate_config(apply_overrides(base(), ["particles.target_count=3000"]))
    l0 = spacing_for_count(config, 3000)
    sim = Simulation(config)
    assert sim.spacing == l0
    assert abs(sim.state.n - 3000) / 3000 < 0.03
    assert sim.config.particles.spacing == l0  # the resolved configuration records it


FIELDS = {
    "particles.spacing": st.one_of(st.floats(-1.0, 0.0), st.floats(0.004, 0.2)),
    "numerics.source": st.sampled_from(["bdaf", "ddaf", "sdaf", "pnd", "SDAF", "foo", ""]),
    "numerics.smoothing_length": st.floats(-1.0, 4.0),
    "numerics.surface_threshold": st.floats(-0.5, 1.5),
    "time.end_time": st.one_of(st.floats(-1.0, 2.0), st.text(max_size=4),
                               st.sampled_from([float("inf"), float("nan")])),
    "time.courant": st.floats(-0.5, 1.5),
    "tank.wall_layers": st.integers(-2, 8),
    "fluid.0.upper": st.lists(st.floats(-0.5, 2.0), min_size=1, max_size=4),
    "probes.0.position": st.lists(st.floats(-2.0, 3.0), min_size=2, max_size=2),
    "solver.method": st.sampled_from(["cg", "bicgstab", "direct", "gmres"]),
    "physics.density": st.one_of(st.floats(-10.0, 2000.0), st.booleans()),
    "physics.gravity": st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                min_size=2, max_size=2),
    "domain.lower": st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
    "domain.upper": st.lists(st.floats(-0.5, 2.0), min_size=2, max_size=2),
    "health.max_speed": st.one_of(st.floats(-1.0, 20.0), st.just(float("inf"))),
    "health.dt_min": st.floats(-1e-4, 1e-3),
    "health.max_lost_fraction": st.floats(-0.5, 1.5),
    "health.ppe_unconverged": st.sampled_from(["stop", "warn", "ignore"]),
    "health.max_unconverged_steps": st.integers(-2, 20),
    "output.checkpoint_interval": st.floats(-1.0, 1.0),
    "numerics.unknown_key": st.integers(),
    "bogus": st.integers(),
}


#: Configurations the property test tries (hypothesis reports them with
#: --hypothesis-show-statistics; the test records them in CONFIGS_TRIED).
PROPERTY_EXAMPLES: int = 300
CONFIGS_TRIED: dict[str, int] = {"accepted": 0, "rejected": 0}


@settings(max_examples=PROPERTY_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(sorted(FIELDS)), st.none(), min_size=1, max_size=4)
       .flatmap(lambda keys: st.fixed_dictionaries({k: FIELDS[k] for k in keys})))
def test_every_config_is_accepted_or_rejected_in_one_line(overrides: dict) -> None:
    try:
        config = validate_config(apply_overrides(base(), overrides))
        # resolving the derived defaults (spacing, dt_max) may still reject it, in one line
        sim = Simulation(config)
    except ConfigError as exc:
        CONFIGS_TRIED["rejected"] += 1
        message = str(exc)
        assert message and "\n" not in message
        assert "Traceback" not in message
        named = [k for k in overrides if k.split(".")[0] in message or k in message]
        assert named or "particles.spacing" in message or "fluid" in message, message
        return
    CONFIGS_TRIED["accepted"] += 1
    assert isinstance(config, CaseConfig)
    # an accepted configuration builds particles
    assert sim.state.count(0) > 0


def test_property_test_tried_many_configurations() -> None:
    """Runs after the property test (file order): report how many configurations it tried."""
    total = sum(CONFIGS_TRIED.values())
    print(f"property test: {total} configurations ({CONFIGS_TRIED['accepted']} accepted, "
          f"{CONFIGS_TRIED['rejected']} rejected)")
    if total:  # zero when the property test was deselected
        assert total >= 100 and CONFIGS_TRIED["accepted"] > 0 and CONFIGS_TRIED["rejected"] > 0


def test_non_finite_and_domain_inputs_are_rejected() -> None:
    cases = {
        "time.end_time=inf": "time.end_time = inf: Input should be a finite number",
        "physics.gravity=[nan, -9.81]": "physics.gravity.0",
        "domain.upper=[0.5, 0.5]": "fluid.0 = [0.0, 0.0]..[0.68, 0.12]: outside the domain",
        "domain.lower=[2.0, 2.0]": "lower must be below upper",
        "health.ppe_unconverged=ignore": "health.ppe_unconverged",
        "output.checkpoint_interval=-1": "output.checkpoint_interval",
    }
    for setting, expected in cases.items():
        with pytest.raises(ConfigError, match=expected.replace("[", r"\[").replace("]", r"\]")
                           .replace(".", r"\.")):
            validate_config(apply_overrides(base(), [setting]))
    with pytest.raises(ConfigError, match="health.dt_min = 0.001: above time.dt_max"):
        validate_config(apply_overrides(base(), ["health.dt_min=1e-3", "time.dt_max=1e-4"]))


def test_user_guide_documents_every_option() -> None:
    from pathlib import Path

    from mpsflow.config import option_reference

    guide = (Path(__file__).parents[1] / "docs" / "user-guide.md").read_text()
    missing = [key for key, _, _ in option_reference() if f"`{key}`" not in guide]
    assert not missing, f"options missing from docs/user-guide.md: {missing}"


@pytest.mark.parametrize("key", sorted(k for k, (opt, _) in numerics_options().items()
                                       if opt.annotation in (int, float, bool)))
def test_a_component_option_given_as_text_is_refused_naming_it(key: str) -> None:
    # numbers and booleans of the components are strict: "0.1" in a TOML file is text
    opt = numerics_options()[key][0]
    for text in ("0.1", "1", "true"):
        with pytest.raises(ConfigError, match=rf"numerics\.{key}"):
            validate_config({**base(), "numerics": {key: text}})
    validate_config({**base(), "numerics": {key: opt.default}})


@pytest.mark.parametrize(("dimension", "down", "re_lap"),
                         [(2, [0.0, -9.81], 4.0), (3, [0.0, 0.0, -9.81], 2.6)])
def test_defaults_not_given_are_those_of_the_dimension(
        dimension: int, down: list[float], re_lap: float) -> None:
    block = {"lower": [0.0] * dimension, "upper": [0.2] * dimension}
    config = validate_config({"dimension": dimension, "particles": {"spacing": 0.02},
                              "fluid": [block]})
    assert config.physics.gravity == down
    assert config.numerics.laplacian_radius == re_lap
    given = validate_config({"dimension": dimension, "particles": {"spacing": 0.02},
                             "fluid": [block], "numerics": {"laplacian_radius": 3.1}})
    assert given.numerics.laplacian_radius == 3.1
    # a gravity of the other dimension is refused in one line naming the field
    other = [0.0] * (5 - dimension - 1) + [-9.81]
    with pytest.raises(ConfigError, match=r"^physics.gravity = .*needs \d components"):
        validate_config({"dimension": dimension, "particles": {"spacing": 0.02},
                         "fluid": [block], "physics": {"gravity": other}})
