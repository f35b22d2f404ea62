"""The ``schemes`` study: the pruned grid, its metrics and ranking, on the reduced (CI) runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mpsflow.io import read_csv
from mpsflow.methods import SOURCE_TERMS
from mpsflow.studies import STUDIES, hydrostatic, metrics
from mpsflow.studies.runner import RunSpec, run_all
from mpsflow.studies.schemes import (
    DEFAULT,
    DIMENSIONS,
    GRID_SETTINGS,
    analyze_schemes,
    schemes,
    schemes_specs,
    study_folders,
)

#: The run that stops: a PPE limited to one iteration, stopped at its first unconverged step.
FAILING = "kk@hyd30"


def test_grid_is_paper_sources_plus_one_factor_at_a_time() -> None:
    grid = schemes()
    assert next(iter(grid.items())) == (DEFAULT, {})  # the default configuration first
    modern = list(grid.values())[1]
    for source in SOURCE_TERMS.names():  # (a) every source with the paper's operators
        assert grid[source] == {d.key: d.paper for d in DIMENSIONS} | {"source": source}
    for label, choice in list(grid.items())[2:]:  # (b) the others differ from one base
        differs = [d.key for d in DIMENSIONS if choice[d.key] != modern[d.key]]
        is_paper = all(choice[d.key] == d.paper for d in DIMENSIONS[1:])
        assert is_paper or len(differs) == 1, label
    specs = schemes_specs()
    assert len({s.label for s in specs}) == len(specs) == len(grid) * 10
    ladder = {s.label.split("@")[1]: s.overrides["time.dt_max"] for s in specs
              if s.label.startswith("ddaf@hyd12")}  # (c) dt_max 1x, 2x, 4x of 0.01 s/m x l0
    assert ladder == pytest.approx({"hyd12-dt1": 1.2e-4, "hyd12-dt2": 2.4e-4, "hyd12-dt4": 4.8e-4})
    # the grid runs at the paper's cap with the fixed gamma; the default sets nothing
    # beyond the case (its own scheme and cap), so hyd6 runs it at 0.04 s/m x l0
    by_label = {s.label: s for s in specs}
    assert GRID_SETTINGS.items() <= by_label["ddaf@hyd6"].overrides.items()
    default = by_label[f"{DEFAULT}@hyd6"]
    assert not any(k.startswith("numerics.") or k in GRID_SETTINGS for k in default.overrides)
    assert default.resolved()["time"]["dt_max"] == pytest.approx(0.04 * 0.006)
    assert by_label["ddaf@hyd6"].resolved()["time"]["dt_max"] == pytest.approx(0.01 * 0.006)


def test_surface_metrics_on_a_lattice() -> None:
    l0 = 0.01
    x, y = (a.ravel() for a in np.meshgrid(np.arange(20) * l0, np.arange(10) * l0))
    depth = metrics.column_tops(x, y, 2 * l0) - y
    assert depth.min() == 0.0 and depth.max() == pytest.approx(9 * l0)
    flagged = (y > 8.5 * l0) | ((x == 0.0) & (y == 0.0))  # the top row and one deep particle
    assert metrics.deep_surface_fraction(x, y, flagged, 3 * l0, 2 * l0) == pytest.approx(1 / 200)
    pnd = np.where(y < 4.5 * l0, 2.0, 1.0)
    assert metrics.bulk_pnd(x, y, pnd, 3 * l0, 2 * l0) == pytest.approx((5 * 2 + 1) / 6)
    t = np.array([0.0, 1.0, 2.0])
    assert metrics.crossing_time(t, np.array([0.0, 1.0, 3.0]), 2.0) == pytest.approx(1.5)
    assert np.isnan(metrics.crossing_time(t, t, 5.0))


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    out = tmp_path_factory.mktemp("schemes")
    specs = schemes_specs(True)
    paper_ddaf = next(s for s in specs if s.label == "ddaf@hyd30")
    failing = RunSpec(FAILING, "hydrostatic", {**paper_ddaf.overrides, "numerics.source": "kk",
                                               "solver.max_iterations": 1,
                                               "health.max_unconverged_steps": 1})
    folders = run_all([*specs, failing], out, workers=2)
    analyze_schemes(folders, out, reduced=True)
    return out, folders


def test_every_run_is_a_row_with_physical_metrics(study: tuple[Path, dict[str, Path]]) -> None:
    out, folders = study
    table = read_csv(out / "table_schemes_runs.csv")
    rows = {run: {k: table[k][i] for k in table} for i, run in enumerate(table["run"])}
    assert set(rows) == set(study_folders(out, True)) | {FAILING}
    assert rows[FAILING]["status"].startswith("failed:")
    for spec in schemes_specs(True):
        row, run_dir = rows[spec.label], folders[spec.label]
        assert row["status"] == "ok", row
        summary = json.loads((run_dir / "summary.json").read_text())
        assert row["cost_ms_per_step"] == pytest.approx(1e3 * summary["wall_time"]
                                                        / summary["steps"], rel=1e-3)
        reference = hydrostatic.run_metrics(run_dir)
        assert row["mean_error_pct"] == pytest.approx(reference["mean_error_pct"], rel=1e-3)
        assert row["through_wall"] == 0 and row["lost"] == 0
        assert all(np.isfinite(row[k]) for k in ("noise_index_p", "field_noise_pct",
                                                 "surface_drift_l0", "volume_drift_pct"))
    for label in ("ddaf@hyd30", "bdaf@hyd30"):  # the paper's schemes in a coarse tank at rest
        row = rows[label]
        assert abs(row["mean_error_pct"]) < 5.0 and 0.0 < row["noise_index_p"] < 200.0
        assert abs(row["surface_drift_l0"]) < 0.5 and abs(row["volume_drift_pct"]) < 2.0
        assert row["deep_flagged_pct"] == 0.0  # the PND test flags no deep particle at rest


def test_ranking_has_every_scheme_and_reports_the_failure(
        study: tuple[Path, dict[str, Path]]) -> None:
    out, _ = study
    ranking = read_csv(out / "ranking_schemes.csv")
    assert sorted(ranking["scheme"]) == sorted([*schemes(True), "kk"])
    runs = read_csv(out / "table_schemes_runs.csv")
    for scheme, error in zip(ranking["scheme"], ranking["mean_error_pct"], strict=True):
        if scheme == "kk":
            assert np.isnan(error)
        else:
            assert error == pytest.approx(runs["mean_error_pct"][
                list(runs["run"]).index(f"{scheme}@hyd30")], rel=1e-3)
    text = (out / "ranking_schemes.md").read_text()
    kk_line = next(line for line in text.splitlines() if line.startswith("| 5 | kk |"))
    assert "failed (hyd30)" in kk_line and "hyd30: failed:" in kk_line
    assert "—" in text  # the cases the reduced study does not run
    assert (out / "schemes_pressure_top.png").stat().st_size > 10_000
    assert STUDIES["schemes"].specs is schemes_specs
