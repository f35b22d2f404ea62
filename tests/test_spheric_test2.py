"""The spheric-test2 study (issue 25, items 3-4): the shipped MARIN series, the metric
definitions on synthetic series, the measured events' physical order, and the reduced
study end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_studies import check_png

from mpsflow.cases.spheric_test2 import COLUMN_HEIGHT
from mpsflow.io import read_csv
from mpsflow.studies import run_study, spheric_test2
from mpsflow.studies.spheric_test2 import (
    COLUMNS,
    arrival,
    events,
    experiment,
    experiment_row,
    rms_difference,
    targets,
)

T = np.arange(6001) * 0.001  # 0-6 s, 1 ms


@pytest.mark.parametrize("kind", ["heights", "pressures"])
def test_shipped_experiment_matches_shared_data(kind: str) -> None:
    shared = Path(__file__).parents[1].parent / "shared" / "data"
    shipped = Path(__file__).parents[1] / "src" / "mpsflow" / "data"
    name = f"spheric_test2_marin_{kind}.csv"
    if not (shared / name).exists():
        pytest.skip("no shared/ beside this checkout")
    assert (shipped / name).read_text() == (shared / name).read_text()


def test_experiment_reads_both_series() -> None:
    data = experiment()
    assert list(data["heights"]) == ["time", "H1", "H2", "H3", "H4"]
    assert list(data["pressures"]) == ["time", *(f"P{k}" for k in range(1, 9))]
    assert data["heights"]["time"].size == data["pressures"]["time"].size == 1479


def test_arrival_of_a_rise_and_of_the_reservoir_fall() -> None:
    ramp = np.clip(T - 0.3, 0.0, None)  # 1 m/s from t = 0.3: reaches 0.01 m at 0.31 s
    assert arrival("H2", T, ramp) == pytest.approx(0.31, abs=1e-9)
    shifted = np.clip(T - 0.33, 0.0, None)
    assert arrival("H2", T, shifted) - arrival("H2", T, ramp) == pytest.approx(0.03, abs=1e-9)
    assert np.isnan(arrival("H1", T, np.zeros_like(T)))  # never wet
    # at rest 0.55 m, falling 0.5 m/s from t = 0.4: 0.055 m below at 0.51 s
    fall = np.where(T < 0.4, 0.55, 0.55 - 0.5 * (T - 0.4))
    assert arrival("H4", T, fall) == pytest.approx(0.51, abs=1e-9)
    assert arrival("H4", T, fall + 0.01) == pytest.approx(0.51, abs=1e-9)  # offset-free
    assert np.isnan(arrival("H4", T, np.full_like(T, 0.55)))


def test_rms_difference_over_the_run_and_at_most_6_s() -> None:
    measured_t = np.arange(0.0, 7.39, 0.005)
    h = 0.1 + 0.05 * np.sin(measured_t)
    sim = 0.1 + 0.05 * np.sin(T)
    assert rms_difference(T, sim, measured_t, h) == pytest.approx(0.0, abs=1e-6)
    assert rms_difference(T, sim + 0.02, measured_t, h) == pytest.approx(0.02, rel=1e-3)
    later = h + 0.5 * (measured_t > 6.0)  # differs only after 6 s: not counted
    assert rms_difference(T, sim, measured_t, later) == pytest.approx(0.0, abs=1e-6)
    early = T[T <= 2.0]  # a run to 2 s is compared over 0-2 s
    assert rms_difference(early, sim[T <= 2.0] + 0.02, measured_t, h) == pytest.approx(
        0.02, rel=1e-3)


def test_impact_start_and_first_peak_of_a_known_pulse() -> None:
    # rises 1e5 Pa/s from 0.4 s to 5000 Pa at 0.45 s, back to 0 at 0.5 s; a larger
    # second peak at 0.7 s lies beyond the 0.5 sqrt(H/g) = 0.118 s window
    p = np.clip(5000.0 - 1e5 * np.abs(T - 0.45), 0.0, None)
    p += np.clip(9000.0 - 1e5 * np.abs(T - 0.7), 0.0, None)
    heights = {"time": T, **{g: np.zeros_like(T) for g in ("H1", "H2", "H3")},
               "H4": np.full_like(T, COLUMN_HEIGHT)}
    got = events(heights, {"time": T, **{f"P{k}": p for k in range(1, 5)}})
    assert got["P1_start_s"] == pytest.approx(0.406)  # first sample above 0.1 rho g H = 540 Pa
    assert got["P1_peak_pa"] == pytest.approx(5000.0)
    assert got["P1_peak_time_s"] == pytest.approx(0.45)


def test_targets_met_missed_and_not_judged() -> None:
    measured = experiment_row(experiment())
    row = {k: float("nan") for k in COLUMNS} | {
        "end_s": 6.0, "spacing_mm": 20.0, "through_wall": 0, "P1_start_diff_s": -0.01,
        **{f"H{k}_arrival_diff_s": 0.04 for k in (2, 3, 4)},
        **{f"H{k}_rms_pct": 10.0 for k in (1, 2, 3)}, "H4_rms_pct": 16.0}
    got = {name: c["result"] for name, c in targets(row, measured).items()}
    assert got["H1 arrival - exp (s)"] == "missed"  # measured at 0.92 s, never simulated
    assert got["H2 arrival - exp (s)"] == got["H4 arrival - exp (s)"] == "met"
    assert got["H3 RMS h - exp (% of exp peak)"] == "met"
    assert got["H4 RMS h - exp (% of exp peak)"] == "missed"
    assert got["P1 impact start - exp (s)"] == got["particles through walls"] == "met"
    short = targets(row | {"end_s": 0.6}, measured)
    assert short["H1 arrival - exp (s)"]["result"] == "n/a"  # 0.92 s is after the run


def test_measured_events_come_in_the_physical_order() -> None:
    got = experiment_row(experiment())
    # the data README: first above 0.01 m at 0.195 (H3), 0.36 (H2), 0.92 s (H1)
    assert got["H3_arrival_s"] < got["H2_arrival_s"] < got["H1_arrival_s"]
    for gauge, readme in (("H3", 0.195), ("H2", 0.36), ("H1", 0.92)):
        assert got[f"{gauge}_arrival_s"] == pytest.approx(readme, abs=0.01), gauge
    assert 0.2 < got["H4_arrival_s"] < 0.4  # measured 0.298 s: the reservoir drains
    # the README's order at 500 Pa: 0.393, 0.410, 0.423, 0.429 s (full-rate samples)
    starts = [got[f"P{k}_start_s"] for k in range(1, 5)]
    assert starts == sorted(starts) and starts[0] < starts[1]
    assert got["P1_start_s"] == pytest.approx(0.395, abs=0.005)
    assert got["P1_peak_pa"] == pytest.approx(11239, abs=1)  # the README's P1 peak


def test_reduced_study_writes_its_tables_and_figures(tmp_path: Path) -> None:
    # l0 = 80 mm (1365 fluid, 11 761 particles), 0.6 s, 188 steps, measured with numba's
    # cache warm, one thread on a 2-core machine shared with other jobs: 13 s of stepping
    # (69 ms per step), 22 s for the whole test (the run, the analysis twice); the first
    # run after the sources change compiles the kernels first (this test: 111 s)
    run_study("spheric-test2", tmp_path, reduced=True, workers=1)
    for name in ("spheric_test2_heights.png", "spheric_test2_pressures.png",
                 "snapshot_pressure_00_view.png", "snapshot_pressure_00_slice.png",
                 "snapshot_pressure_01_view.png", "snapshot_pressure_01_slice.png"):
        check_png(tmp_path / name)
    assert (tmp_path / "table_spheric_test2.md").exists()
    table = read_csv(tmp_path / "table_spheric_test2.csv")
    assert list(table["run"]) == ["experiment", "l80"]
    run = {key: values[1] for key, values in table.items()}
    assert run["status"] == "ok" and run["fluid"] == 1365
    assert run["through_wall"] == 0 and run["lost"] == 0  # measured: 0 and 0
    # the front passes H3 (1.488 m), then H2 (0.992 m), then hits the obstacle (0.8245 m):
    # measured 0.231, 0.387, 0.426 s (experiment 0.194, 0.358, 0.395 s)
    assert run["H3_arrival_s"] < run["H2_arrival_s"] < run["P1_start_s"] < 0.6
    # the reservoir drains: H4 falls 0.055 m below its initial 0.557 m at 0.309 s
    assert 0.2 < run["H4_arrival_s"] < 0.5
    probes = read_csv(tmp_path / "runs" / "l80" / "probes.csv")
    assert probes["H4.height"][0] > 0.54 and probes["H4.height"][-1] < 0.45  # 0.560 -> 0.399
    targets_csv = read_csv(tmp_path / "targets_spheric_test2.csv")
    result = dict(zip(targets_csv["target"], targets_csv["result"], strict=True))
    assert result["H1 arrival - exp (s)"] == "n/a"  # measured at 0.92 s, after the run
    assert result["particles through walls"] == "met"
    # a partial study (l40 not run) still tabulates and judges the finished run
    partial = tmp_path / "partial"
    partial.mkdir()
    spheric_test2.analyze({"l80": tmp_path / "runs" / "l80", "l40": tmp_path / "runs" / "l40"},
                          partial)
    rows = read_csv(partial / "table_spheric_test2.csv")
    assert list(rows["status"]) == ["measured (MARIN)", "ok", "pending"]
    assert "run l80" in (partial / "targets_spheric_test2.md").read_text()
