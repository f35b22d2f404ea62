"""Run-time health checks: each failure stops in one line (what, when, where) and saves the
last good state; warnings and wall crossings go into the summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mpsflow.cases as cases
import mpsflow.simulation as simulation
from mpsflow.checkpoint import CHECKPOINT_NAME
from mpsflow.io import read_checkpoint, read_csv
from mpsflow.particles import FLUID
from mpsflow.simulation import Simulation, SimulationError

#: Coarse, short runs (a few hundred particles), at the paper's dt cap (dt = 2e-4 s,
#: which the messages' times below assume).
COARSE = {"spacing": 0.02, "output__frame_interval": 0.004, "time__dt_max_per_spacing": 0.01}


def fault_after(monkeypatch: pytest.MonkeyPatch, step: int, fault, before: bool = False
                ) -> None:
    """Make ``fault(state)`` corrupt the state at the end of step ``step`` (1-based), or at
    its start (inside the step, after the simulation kept its last good state)."""
    real = simulation.advance
    calls = {"n": 0}

    def advance(state, *args, **kwargs):
        calls["n"] += 1
        if before and calls["n"] == step:
            fault(state)
        info = real(state, *args, **kwargs)
        if not before and calls["n"] == step:
            fault(state)
        return info

    monkeypatch.setattr(simulation, "advance", advance)


def at(state, particle_id: int) -> int:
    """Index of the particle with id ``particle_id`` now (the run re-sorts the particles)."""
    return int(np.flatnonzero(state.ids == particle_id)[0])


def stopped_run(sim: Simulation, out: Path) -> SimulationError:
    with pytest.raises(SimulationError) as err:
        sim.run(out_dir=out)
    return err.value


def check_saved(out: Path, message: str, kind: str, last_good_step: int) -> dict:
    """summary.json records the fatal event; checkpoint.npz holds the finite state before."""
    assert "\n" not in message
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped"
    assert summary["stop_reason"] == message
    fatal = [e for e in summary["health_events"] if e["fatal"]]
    assert [e["kind"] for e in fatal] == [kind]
    data = read_checkpoint(out / CHECKPOINT_NAME)
    assert int(data["clock.step"]) == last_good_step
    for name in ("state.position", "state.velocity", "state.pressure"):
        assert np.isfinite(data[name]).all()
    steps = read_csv(out / "steps.csv")
    assert steps["step"].tolist() == list(range(1, last_good_step + 1))
    assert "stopped: " + message in (out / "run.log").read_text()
    return summary


def test_non_finite_pressure_stops_with_ids_and_saves_last_good_state(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = cases.hydrostatic(end_time=0.02, **COARSE)
    victim = int(np.flatnonzero(sim.state.kind == FLUID)[7])
    vid = int(sim.state.ids[victim])
    fault_after(monkeypatch, 12, lambda s: s.pressure.__setitem__(at(s, vid), np.nan))
    err = stopped_run(sim, tmp_path / "r")
    message = str(err)
    assert message.startswith("step 12, t = 0.0024 s: non-finite pressure, position or velocity"
                              " at 1 particles")
    assert f"ids [{vid}]" in message and "first at [" in message
    assert err.event is not None and err.event.ids == [vid]
    check_saved(tmp_path / "r", message, "non_finite", 11)


@pytest.mark.filterwarnings("ignore:invalid value encountered")
def test_nan_position_during_the_step_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    sim = cases.hydrostatic(end_time=0.02, **COARSE)
    victim = int(np.flatnonzero(sim.state.kind == FLUID)[0])
    vid = int(sim.state.ids[victim])
    fault_after(monkeypatch, 6, lambda s: s.velocity.__setitem__(at(s, vid), np.inf),
                before=True)
    with pytest.raises(SimulationError, match=r"^step 6, t = 0.0012 s: non-finite position "
                       r"during the step \(last finite position given\) at \d+ particles "
                       rf"\(ids \[{vid}, "):
        sim.run()
    assert sim.last_good is not None and sim.last_good.step == 5


def test_too_fast_particle_stops_and_the_run_resumes_with_a_higher_limit(tmp_path: Path) -> None:
    out = tmp_path / "db"
    sim = cases.dam_break(end_time=0.03, health__max_speed=0.3, **COARSE)
    err = stopped_run(sim, out)
    message = str(err)
    assert "fluid speed" in message and "exceeds health.max_speed = 0.3 m/s" in message
    assert "(ids [" in message and "fastest at [" in message
    step = int(message.split(",")[0].split()[1])
    check_saved(out, message, "too_fast", step - 1)
    # resume from the saved state with a higher limit: the run completes in the same folder
    resumed = Simulation.resume(out, ["health.max_speed=10.0"])
    assert resumed.step_count == step - 1
    result = resumed.run()
    assert result.status == "completed"
    assert 0.03 - 1e-12 <= resumed.time < 0.03 + resumed.time_step()
    steps = read_csv(out / "steps.csv")
    assert steps["step"].tolist() == list(range(1, resumed.step_count + 1))


def test_dt_below_floor_stops_before_the_step(tmp_path: Path) -> None:
    # dt_max = 2e-4 s at l0 = 0.02 m; a floor above the first adaptive dt that drops below it
    sim = cases.dam_break(end_time=0.05, health__dt_min=1.5e-4, time__courant=0.001, **COARSE)
    err = stopped_run(sim, tmp_path / "r")
    message = str(err)
    assert "adaptive dt = " in message and "fell below health.dt_min = 0.00015 s" in message
    assert "fastest particle id" in message
    step = int(message.split(",")[0].split()[1])  # the step that would have been made
    check_saved(tmp_path / "r", message, "dt_collapse", step - 1)


def test_ppe_not_converging_stops_or_warns(tmp_path: Path) -> None:
    stop = cases.hydrostatic(end_time=0.01, solver__max_iterations=2,
                             health__max_unconverged_steps=3, **COARSE)
    err = stopped_run(stop, tmp_path / "stop")
    assert str(err).startswith("step 3, t = 0.0006 s: the PPE did not converge in 3 consecutive "
                               "steps (health.max_unconverged_steps = 3); last solve: 2 "
                               "iterations (solver.max_iterations = 2), residual")
    check_saved(tmp_path / "stop", str(err), "ppe_unconverged", 2)
    warn = cases.hydrostatic(end_time=0.002, solver__max_iterations=2,
                             health__ppe_unconverged="warn", **COARSE)
    result = warn.run()
    assert result.status == "completed"
    assert result.summary["ppe_unconverged_steps"] == warn.step_count == 10
    events = result.summary["health_events"]
    assert [(e["kind"], e["step"], e["fatal"]) for e in events] == [("ppe_unconverged", 1, False)]


def test_losing_fluid_through_the_domain_boundary_stops() -> None:
    # a free-falling block with no tank, in a domain 1 cm deeper than the block; without
    # shifting it falls as one, so its bottom row leaves together
    sim = Simulation.from_dict({
        "name": "drop", "particles": {"spacing": 0.02},
        "fluid": [{"lower": [0.0, 0.1], "upper": [0.1, 0.2]}],
        "domain": {"lower": [-0.1, 0.09], "upper": [0.2, 0.3]},
        "time": {"end_time": 0.2}, "numerics": {"shifting": "none"},
    })
    with pytest.raises(SimulationError, match=r"^step \d+, t = [\d.]+ s: 5 of 25 fluid particles "
                       r"\(20 %\) have left the domain \[-0.1, 0.09\]..\[0.2, 0.3\]; allowed: "
                       r"health.max_lost_fraction = 0.1 \(last ids \[0, 5, 10, 15, 20\], at \["):
        sim.run()
    # with a looser limit the same run goes on, and the first loss is a warning
    sim = Simulation.from_dict({
        "name": "drop", "particles": {"spacing": 0.02},
        "fluid": [{"lower": [0.0, 0.1], "upper": [0.1, 0.2]}],
        "domain": {"lower": [-0.1, 0.09], "upper": [0.2, 0.3]},
        "time": {"end_time": 0.07}, "health": {"max_lost_fraction": 1.0},
    })
    result = sim.run()
    lost = [e for e in result.summary["health_events"] if e["kind"] == "fluid_lost"]
    assert len(lost) == 1 and not lost[0]["fatal"] and sim.lost > 0


def test_wall_crossing_is_reported_in_the_summary(monkeypatch: pytest.MonkeyPatch) -> None:
    sim = cases.hydrostatic(end_time=0.004, **COARSE)
    victim = int(np.flatnonzero(sim.state.kind == FLUID)[0])
    vid = int(sim.state.ids[victim])

    def push_through_left_wall(state):
        state.position[at(state, vid), 0] = -1.5 * sim.spacing  # behind the first wall layer

    fault_after(monkeypatch, 4, push_through_left_wall)
    result = sim.run()
    walls = result.summary["particles_through_walls"]
    assert walls["ever"] == 1 and walls["ids"] == [vid]
    events = [e for e in result.summary["health_events"] if e["kind"] == "wall_crossing"]
    assert len(events) == 1 and events[0]["step"] == 4 and events[0]["ids"] == [vid]


def test_particle_through_a_wall_and_out_of_the_domain_counts_as_both(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # One fluid particle ends a step behind the left wall, inside the domain (kept); another
    # behind the floor and below the domain (removed): both are wall crossings, the
    # second is also lost, and the summary counts only the first as still beyond the walls.
    sim = Simulation.from_dict({
        "name": "tank", "particles": {"spacing": 0.02},
        "tank": {"lower": [0.0, 0.0], "upper": [0.3, 0.3], "wall_layers": 2, "dummy_layers": 2},
        "fluid": [{"lower": [0.0, 0.0], "upper": [0.3, 0.1]}],
        "domain": {"lower": [-0.1, -0.05], "upper": [0.4, 0.4]},
        "time": {"end_time": 0.004}, "health": {"max_lost_fraction": 1.0},
    })
    picked = {}

    def through(state):
        # the removed particle comes first in the state: the screen must list the kept first
        fluid = np.flatnonzero(state.kind == FLUID)
        state.position[fluid[-1]] = [-0.75 * sim.spacing, 0.05]
        state.position[fluid[0]] = [0.1, -0.08]  # below the domain
        picked.update(kept=int(state.ids[fluid[-1]]), gone=int(state.ids[fluid[0]]))

    fault_after(monkeypatch, 2, through)
    screens = []
    real_screen = sim.health.screen

    def screen(*args):
        screens.append(real_screen(*args))
        return screens[-1]

    monkeypatch.setattr(sim.health, "screen", screen)
    result = sim.run()
    kept_id, gone_id = picked["kept"], picked["gone"]
    second = screens[1]
    assert (second.outside, second.beyond_walls, second.crossed_kept) == (1, 2, 1)
    assert second.crossed_ids.tolist() == [kept_id, gone_id]  # kept first
    assert sim.lost == 1 and gone_id not in sim.state.ids
    walls = result.summary["particles_through_walls"]
    assert walls["ever"] == 2 and sorted(walls["ids"]) == sorted([kept_id, gone_id])
    events = [e for e in result.summary["health_events"] if e["kind"] == "wall_crossing"]
    assert len(events) == 1 and events[0]["step"] == 2
    assert events[0]["ids"] == [kept_id, gone_id]
    assert [e["kind"] for e in result.summary["health_events"]].count("fluid_lost") == 1


def test_cli_health_stop_is_one_line_with_status_3(tmp_path: Path) -> None:
    out = tmp_path / "r"
    proc = subprocess.run(
        [sys.executable, "-m", "mpsflow.cli", "run", "dam-break", "--set",
         "particles.spacing=0.02", "--set", "time.end_time=0.03", "--set",
         "health.max_speed=0.3", "--quiet", "--out", str(out)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: step ")
    assert "exceeds health.max_speed" in lines[0]
    assert f"saved: mpsflow run --resume {out}" in lines[0]
    assert (out / CHECKPOINT_NAME).exists()


@pytest.mark.parametrize("seed", range(5))
def test_compiled_screens_match_numpy(seed):
    # The per-step screen (health._screen) and max_speed are compiled single passes; they
    # must flag exactly what the numpy expressions they replaced flag, NaN and inf included.
    from mpsflow.health import BEYOND_WALLS, NON_FINITE, OUTSIDE_DOMAIN, _screen
    from mpsflow.particles import ALL_KINDS, WALL, max_speed

    rng = np.random.default_rng(seed)
    for _ in range(40):
        # sizes beyond one block of _screen's parallel pass (1024 particles) too
        n = int(rng.integers(1, 300) if rng.uniform() < 0.8 else rng.integers(1000, 5000))
        d = int(rng.integers(2, 4))
        pos, vel, p = rng.uniform(-0.2, 1.2, (n, d)), rng.normal(size=(n, d)), rng.normal(size=n)
        for arr in (pos, vel, p):
            hit = rng.uniform(size=arr.shape) < 0.02
            arr[hit] = rng.choice([np.nan, np.inf, -np.inf], int(hit.sum()))
        kind = rng.choice([FLUID, WALL], n).astype(np.int8)
        lo, up = np.zeros(d), np.ones(d)
        wall_lo, wall_up = np.full(d, 0.1), np.full(d, 0.9)
        fluid = kind == FLUID
        inside = np.all((pos >= lo) & (pos <= up), axis=1)
        in_tank = (pos >= wall_lo).all(axis=1) & (pos[:, :-1] <= wall_up[:-1]).all(axis=1)
        beyond = fluid & ~in_tank & (pos[:, -1] < wall_up[-1])
        finite = np.isfinite(p) & np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1)
        kept = fluid & inside
        speed2 = np.einsum("ij,ij->i", vel[kept], vel[kept])
        # an obstacle's first-layer box inside the tank, and none
        solid = np.stack([np.full(d, 0.4), np.full(d, 0.6)])[None]
        in_solid = fluid & np.all((pos > solid[0, 0]) & (pos < solid[0, 1]), axis=1)
        for walls, solids in ((True, solid), (False, solid), (True, solid[:0])):
            flags = np.empty(n, dtype=np.uint8)
            counts = _screen(p, pos, vel, kind, lo, up, wall_lo, wall_up, walls, solids, flags)
            crossed = (beyond & walls) | (in_solid if len(solids) else False)
            assert np.array_equal((flags & NON_FINITE) != 0, ~finite)
            assert np.array_equal((flags & OUTSIDE_DOMAIN) != 0, fluid & ~inside)
            assert np.array_equal((flags & BEYOND_WALLS) != 0, crossed)
            assert not (flags & ~np.uint8(7)).any()
            assert counts[:3] == ((~finite).sum(), (fluid & ~inside).sum(), crossed.sum())
            if np.isfinite(speed2).all():  # NaN speeds: the screen raises before using them
                np.testing.assert_allclose(counts[3], speed2.max(initial=0.0), rtol=1e-14)
        for only, rows in ((FLUID, fluid), (ALL_KINDS, np.ones(n, dtype=bool))):
            v = vel[rows]
            speed = np.sqrt(np.einsum("ij,ij->i", v, v))
            fastest = max_speed(vel, kind, only)
            if np.isnan(speed).any():
                assert np.isnan(fastest)
            else:
                np.testing.assert_allclose(fastest, speed.max(initial=0.0), rtol=1e-14)
