"""Time-step controls (timestep.py; issue 24 item 6).

* Every control keeps 0 < dt <= the stability limit min(C l0 / u_max, dt_max).
* ``smoothed`` rises by at most the growth fraction per step and falls at once.
* ``quantised`` dt is always a level dt_max / 2^k, rises one level at a time, and a limit
  wandering inside the margin about a level's boundary does not toggle it.
* In a run, the limit binds and each control shapes the dt sequence as stated; a run
  stopped and resumed with the stateful ``smoothed`` control equals the straight run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import mpsflow.cases as cases
from mpsflow.config import ConfigError
from mpsflow.simulation import Simulation
from mpsflow.timestep import DT_CONTROLS, next_dt, stability_limit

DT_MAX = 1.0e-3
limits = st.floats(1e-3 * DT_MAX, DT_MAX)
growths = st.floats(1e-4, 1.0)


def _is_level(dt: float) -> bool:
    k = math.log2(DT_MAX / dt)
    return abs(k - round(k)) < 1e-9


@given(st.sampled_from(DT_CONTROLS), st.lists(limits, min_size=1, max_size=40), growths)
def test_every_control_stays_within_the_stability_limit(control: str, series: list[float],
                                                        growth: float) -> None:
    previous = None
    for limit in series:
        dt = next_dt(control, limit, previous, DT_MAX, growth)
        assert 0.0 < dt <= limit
        if control == "courant":
            assert dt == limit
        if control == "smoothed" and previous is not None:
            assert dt <= (1.0 + growth) * previous * (1 + 1e-12)
        if control == "quantised":
            assert _is_level(dt)
            if previous is not None:
                assert dt <= 2.0 * previous * (1 + 1e-12)  # one level up at most
        previous = dt


@given(st.integers(0, 6), st.floats(1e-3, 0.5), st.integers(2, 30))
def test_quantised_does_not_toggle_about_a_level_boundary(k: int, margin: float,
                                                          steps: int) -> None:
    level = DT_MAX / 2.0**k
    up = 2.0 * level
    if up > DT_MAX:
        return
    # the limit wanders just below and just above the higher level, inside the margin
    wander = [up * (1.0 + margin * (0.99 if i % 2 else -0.01)) for i in range(steps)]
    previous = next_dt("quantised", up * 0.999, None, DT_MAX, margin)
    assert previous == level
    for limit in wander:
        dt = next_dt("quantised", limit, previous, DT_MAX, margin)
        assert dt == level
        previous = dt
    assert next_dt("quantised", up * (1.0 + margin) * 1.001, level, DT_MAX, margin) == up


def test_smoothed_falls_at_once_and_rises_geometrically() -> None:
    assert next_dt("smoothed", 2e-4, 8e-4, DT_MAX, 0.01) == 2e-4
    dt = 2e-4
    for _ in range(10):
        dt = next_dt("smoothed", DT_MAX, dt, DT_MAX, 0.01)
    assert dt == pytest.approx(2e-4 * 1.01**10, rel=1e-12)


def test_stability_limit() -> None:
    assert stability_limit(0.0, 0.01, 0.2, DT_MAX) == DT_MAX
    assert stability_limit(10.0, 0.01, 0.2, DT_MAX) == pytest.approx(2e-4)
    assert stability_limit(1.0, 0.01, 0.2, DT_MAX) == DT_MAX


#: a coarse dam break whose Courant limit binds: C = 0.05 and dt_max 4 x today's cap.
BINDING = {"spacing": 0.02, "end_time": 0.2, "time__courant": 0.05, "time__dt_max": 8e-4,
           "output__frame_interval": 0.0, "output__checkpoint_interval": 0.0}


class Steps:
    def __init__(self) -> None:
        self.dt: list[float] = []

    def after_step(self, sim: Simulation, info) -> None:
        self.dt.append(info.dt)


def _dts(control: str) -> np.ndarray:
    sim = cases.dam_break(**BINDING, time__dt_control=control)
    steps = Steps()
    sim.run(callbacks=[steps])
    return np.asarray(steps.dt)


def test_controls_shape_the_dt_of_a_run_whose_courant_limit_binds() -> None:
    courant, smoothed, quantised = (_dts(c) for c in DT_CONTROLS)
    assert courant.min() < 0.9 * BINDING["time__dt_max"]  # the limit binds
    rise = smoothed[1:] / smoothed[:-1] - 1.0
    assert rise.max() <= 0.01 + 1e-12
    k = np.log2(BINDING["time__dt_max"] / quantised)
    assert np.allclose(k, np.round(k))
    changes = np.count_nonzero(np.diff(quantised))
    assert changes < 0.1 * np.count_nonzero(np.diff(courant))


def test_a_resumed_smoothed_run_equals_the_straight_run(tmp_path: Path) -> None:
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        run = {**BINDING, "time__dt_control": "smoothed", "end_time": 0.1}
        straight = cases.dam_break(**run)
        straight.run(out_dir=tmp_path / "a")
        cases.dam_break(**{**run, "end_time": 0.05}).run(out_dir=tmp_path / "b")
        resumed = Simulation.resume(tmp_path / "b", ["time.end_time=0.1"])
        assert resumed.clock.dt is not None
        resumed.run()
        assert (tmp_path / "a" / "steps.csv").read_bytes() == \
            (tmp_path / "b" / "steps.csv").read_bytes()
        assert np.array_equal(straight.state.position, resumed.state.position)
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize(("key", "value"), [("time.dt_control", "adaptive"),
                                            ("time.dt_growth", 0.0), ("time.dt_growth", 2.0)])
def test_bad_dt_control_settings_are_refused(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=key.split(".")[1]):
        cases.dam_break(spacing=0.02, **{key.replace(".", "__"): value})
