"""Reduced (coarse, short) versions of the hydrostatic studies: files, bounds, resume."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mpsflow.cases import case_config
from mpsflow.io import read_csv
from mpsflow.simulation import Simulation
from mpsflow.studies import STUDIES, run_study
from mpsflow.studies.runner import execute, run_all

#: Bounds on the average pressure error at P (time mean of |p - exact| / exact, t > 0.2 s)
#: in the reduced studies (l0 = 30 mm, 0.3 s). Measured: bdaf 2.5 %, ddaf 1.9 %, sdaf 3.1 %;
#: pnd 92 %, because the PND source's noise grows like 1/dt^2 and dt_max = 0.01 s/m x l0
#: (equations.md section 16) makes its pressure swing by more than its mean.
AVERAGE_ERROR_BOUND_PCT = {"bdaf": 5.0, "ddaf": 5.0, "sdaf": 6.0, "pnd": 150.0}


def check_png(path: Path) -> None:
    assert path.exists() and path.stat().st_size > 10_000, path
    with Image.open(path) as image:
        assert image.width > 300 and image.height > 200


@pytest.fixture(scope="module")
def formulas(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("formulas")
    return out, run_study("hydrostatic-formulas", out, reduced=True, workers=2)


def test_formulas_study_writes_figures_and_table(formulas: tuple[Path, list[Path]]) -> None:
    out, files = formulas
    for name in ("fig2_divergence_at_P.png", "fig3_pressure_at_P.png",
                 "fig4_pressure_fields.png"):
        check_png(out / name)
    table = read_csv(out / "table_formulas.csv")
    assert sorted(table["run"]) == ["bdaf", "ddaf", "pnd", "sdaf"]
    for run, err, lost in zip(table["run"], table["average_error_pct"], table["lost"],
                              strict=True):
        assert err < AVERAGE_ERROR_BOUND_PCT[run], (run, err)
        assert lost == 0
    for spec in STUDIES["hydrostatic-formulas"].specs(True):
        assert (out / "runs" / spec.label / "summary.json").exists()


def test_rerun_skips_finished_runs_and_resumes_unfinished(
        formulas: tuple[Path, list[Path]]) -> None:
    out, _ = formulas
    specs = STUDIES["hydrostatic-formulas"].specs(True)
    stamps = {s.label: (out / "runs" / s.label / "summary.json").stat().st_mtime_ns
              for s in specs}
    (out / "runs" / "ddaf" / "summary.json").unlink()  # as if interrupted mid-run
    reports: list[tuple[int, int, str]] = []
    run_all(specs, out, workers=1, progress=lambda d, t, label: reports.append((d, t, label)))
    assert reports[0] == (3, 4, "")  # three finished runs were recognised
    assert [r[2] for r in reports[1:]] == ["ddaf"]  # only the unfinished one ran
    for s in specs:
        now = (out / "runs" / s.label / "summary.json").stat().st_mtime_ns
        assert (now == stamps[s.label]) == (s.label != "ddaf")


def test_resolution_study(tmp_path: Path) -> None:
    run_study("hydrostatic-resolution", tmp_path, reduced=True, workers=2)
    check_png(tmp_path / "fig5_error_vs_particles.png")
    check_png(tmp_path / "fig6_fields_by_resolution.png")
    table = read_csv(tmp_path / "table_resolution.csv")
    assert len(table["run"]) == 8
    for run, err in zip(table["run"], table["average_error_pct"], strict=True):
        assert err < AVERAGE_ERROR_BOUND_PCT[run.split("-")[0]] * 2.5, (run, err)


def test_sensitivity_study(tmp_path: Path) -> None:
    run_study("hydrostatic-sensitivity", tmp_path, reduced=True, workers=2)
    ranking = (tmp_path / "ranking_sensitivity.md").read_text()
    for variant in ("default", "density-constant", "density-pnd", "h1.6", "dt-x0.5", "dt-x4"):
        assert f"| {variant} |" in ranking
    table = read_csv(tmp_path / "table_sensitivity.csv")
    assert "sdaf+sphgrad-default" in list(table["run"])


@pytest.mark.parametrize("name", ["hydrostatic-formulas", "hydrostatic-resolution",
                                  "hydrostatic-sensitivity", "martin-moyce",
                                  "dam-break-formulas", "zhou-1999"])
def test_the_papers_studies_run_the_papers_scheme(name: str) -> None:
    # the default scheme changed (issue 24); the paper's studies keep its operators and
    # its dt cap, 0.01 s/m x l0, so their numbers stay those of the paper's scheme
    specs = STUDIES[name].specs(False)
    for spec in specs:
        if "particles.target_count" in spec.overrides:
            continue  # resolving the spacing of a count is a geometry search; below
        numerics = case_config(spec.case, dict(spec.overrides)).numerics
        assert (numerics.laplacian, numerics.surface, numerics.shifting) == (
            "sph", "pnd", "none"), spec.label
        # the MPS gradient; the sensitivity study pairs SDAF with the SPH one on purpose
        assert numerics.gradient == ("sph" if "sphgrad" in spec.label else "mps"), spec.label
        assert numerics.source in ("pnd", "bdaf", "ddaf", "sdaf"), spec.label
        time = spec.resolved()["time"]
        if "time.dt_max" not in spec.overrides:  # the sensitivity study's dt variants
            assert time["dt_max"] == pytest.approx(0.01 * spec.resolved()["particles"]["spacing"])
    counted = [s for s in specs if "particles.target_count" in s.overrides]
    if counted:
        config = case_config(counted[0].case, dict(counted[0].overrides))
        assert config.time.dt_max_per_spacing == 0.01 and config.numerics.gradient == "mps"


def test_shipped_experiment_matches_shared_data() -> None:
    shared = Path(__file__).parents[1].parent / "shared" / "data"
    shipped = Path(__file__).parents[1] / "src" / "mpsflow" / "data"
    name = "martin_moyce_1952_surge_front.csv"
    if not (shared / name).exists():
        pytest.skip("no shared/ beside this checkout")
    assert (shipped / name).read_text() == (shared / name).read_text()


def test_martin_moyce_front_within_15_percent(tmp_path: Path) -> None:
    run_study("martin-moyce", tmp_path, reduced=True, workers=2)
    check_png(tmp_path / "martin_moyce_front.png")
    table = read_csv(tmp_path / "table_martin_moyce.csv")
    assert len(table["run"]) == 8
    for run, dev, used in zip(table["run"], table["rms_deviation_to_t2_pct"],
                              table["points_to_t2"], strict=True):
        assert used >= 3, run  # the comparison covers the experiment's points up to t* = 2
        assert dev < 15.0, (run, dev)


class _StopAfter:
    """Callback that asks the run to stop after ``steps`` steps (as a signal would)."""

    def __init__(self, steps: int) -> None:
        self.steps = steps

    def after_step(self, sim, info) -> None:
        if sim.step_count == self.steps:
            sim.request_stop("test")


def test_interrupted_run_continues_from_its_checkpoint(tmp_path: Path) -> None:
    spec = next(s for s in STUDIES["hydrostatic-formulas"].specs(True) if s.label == "ddaf")
    straight = tmp_path / "straight"
    execute(spec, str(straight))
    cut = tmp_path / "runs" / spec.label
    partial = Simulation(case_config(spec.case, dict(spec.overrides)))
    assert partial.run(out_dir=cut, callbacks=[_StopAfter(40)]).status == "interrupted"
    execute(spec, str(cut))
    assert "resumed from checkpoint.npz at step 40" in (cut / "run.log").read_text()
    assert json.loads((cut / "summary.json").read_text())["status"] == "completed"
    a, b = read_csv(straight / "probes.csv"), read_csv(cut / "probes.csv")
    assert np.array_equal(a["P.pressure"], b["P.pressure"])  # continued, not restarted


def test_run_of_another_configuration_is_replaced_not_resumed(tmp_path: Path) -> None:
    specs = {s.label: s for s in STUDIES["hydrostatic-formulas"].specs(True)}
    folder = tmp_path / "runs" / "ddaf"
    other = Simulation(case_config(specs["bdaf"].case, dict(specs["bdaf"].overrides)))
    other.run(out_dir=folder, callbacks=[_StopAfter(5)])
    execute(specs["ddaf"], str(folder))
    assert "resumed" not in (folder / "run.log").read_text()
    stored = tomllib.loads((folder / "config.toml").read_text())
    assert stored["numerics"]["source"] == "ddaf"


def test_study_worker_exits_when_its_parent_is_gone():
    # exit_with_parent (run by every pool worker) ends the process once the study
    # process that started it is no longer its parent; a pid that is not the parent
    # stands in for a study that was killed.
    script = ("import os; from mpsflow.studies.runner import exit_with_parent; "
              "exit_with_parent(os.getppid() + 10**6, poll=0.05)")
    done = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert done.returncode == 1
