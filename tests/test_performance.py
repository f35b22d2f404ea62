"""The performance work must not move the physics (issue 5).

* Forty dam-break steps match a reference written by the code before the
  optimisations (commit a60d66d: one neighbour list, count + fill assembly,
  Jacobi-CG, no particle sorting), with the old solver settings and with the
  new defaults (AMG hierarchy reuse, Morton sorting), to the PPE's tolerance.
* One and two numba threads give the same results (no race in any parallel loop), in
  the paper's scheme and in the default one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mpsflow.cases import dam_break
from mpsflow.config import PAPER_SCHEME

REFERENCE = Path(__file__).parent / "data" / "dam_break_step_reference.npz"
#: The reference run: l0 = 10 mm (1496 particles), DDAF in the paper's scheme, fixed dt,
#: 40 steps (t = 0.02 s).
PAPER_DDAF = {**PAPER_SCHEME, "numerics.source": "ddaf"}
RUN = {"spacing": 0.01, "time__dt_fixed": 5e-4}
STEPS = 40


def run_steps(scheme: dict | None = None, **overrides) -> dict[str, np.ndarray]:
    """The reference run in ``scheme`` (default: the paper's DDAF), state after STEPS."""
    sim = dam_break(**RUN, **(PAPER_DDAF if scheme is None else scheme), **overrides)
    for _ in range(STEPS):
        sim.step()
    order = np.argsort(sim.state.ids)
    return {k: v[order] for k, v in sim.state.arrays().items()}


@pytest.mark.parametrize("overrides", [
    {"solver__preconditioner": "jacobi", "numerics__sort_interval": 0},
    {},  # the defaults: AMG with hierarchy reuse, Morton sorting every 100 steps
    {"solver__preconditioner": "ic"},  # ICCG: another preconditioner, the same physics
], ids=["old-settings", "defaults", "iccg"])
def test_dam_break_steps_match_pre_optimisation_reference(overrides) -> None:
    ref = np.load(REFERENCE)
    got = run_steps(**overrides)
    order = np.argsort(ref["ids"])
    assert np.array_equal(got["ids"], ref["ids"][order])
    p_ref = ref["pressure"][order]
    assert p_ref.max() > 1000.0  # the column presses on the floor: a real check
    # PPE solved to rtol 1e-8: pressures agree to 1e-6 of their range (measured 1e-9)
    np.testing.assert_allclose(got["pressure"], p_ref, rtol=0, atol=1e-6 * p_ref.max())
    np.testing.assert_allclose(got["position"], ref["position"][order], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["velocity"], ref["velocity"][order], rtol=0, atol=1e-7)


THREADS_SCRIPT = """
import json, sys, numba, numpy as np
sys.path.insert(0, {tests!r})
from test_performance import run_steps
diff = {{}}
for name, scheme in (("paper", None), ("default", {{}})):
    out = {{}}
    for threads in (1, 2):
        numba.set_num_threads(threads)
        out[threads] = run_steps(scheme)
    diff[name] = {{k: float(np.max(np.abs(out[1][k].astype(float) - out[2][k].astype(float)),
                                  initial=0)) for k in out[1]}}
print(json.dumps(diff))
"""


def test_one_and_two_threads_agree() -> None:
    # Every parallel loop writes its own row, so 2 threads must reproduce 1 thread
    # (measured: bit for bit). Run in a child process so that 2 threads exist even on
    # a one-core machine.
    env = dict(os.environ, NUMBA_NUM_THREADS="2")
    script = THREADS_SCRIPT.format(tests=str(Path(__file__).parent))
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=600, check=True)
    diff = json.loads(done.stdout.strip().splitlines()[-1])
    for scheme in ("paper", "default"):
        assert set(diff[scheme]) >= {"position", "velocity", "pressure"}
        assert all(v == 0.0 for v in diff[scheme].values()), (scheme, diff)


REPEAT_SCRIPT = """
import json, numpy as np
from mpsflow import cases
runs = []
for _ in range(2):
    sim = cases.hydrostatic(source="pnd", spacing=0.02, end_time=0.05)
    sim.run()
    runs.append(sim.state.pressure.copy())
print(json.dumps(float(np.max(np.abs(runs[0] - runs[1])))))
"""


def test_a_process_first_run_matches_its_later_runs() -> None:
    # Nothing may carry over from one run to the next in a process: the first AMG build
    # of a process ran its coarsest pseudo-inverse with multi-threaded BLAS, later ones
    # single-threaded, so the first run differed by round-off (and the PND source's
    # hydrostatic mean by 15 %). A fresh child process, so that this run is its first.
    done = subprocess.run([sys.executable, "-c", REPEAT_SCRIPT], capture_output=True, text=True,
                          timeout=600, check=True)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == 0.0


def test_bench_command_reports_throughput_and_phases(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from mpsflow.cli import main
    from mpsflow.integrator import PHASES

    out = tmp_path / "bench.json"
    result = CliRunner().invoke(main, ["bench", "--sizes", "300", "--threads", "1,2", "--steps",
                                       "3", "--warmup", "1", "--repeat", "2", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "particle-steps/s" in result.output and "best of 2; median" in result.output
    assert "--checkpoint FILE times a saved, flowing state" in result.output
    assert "2 threads against 1" in result.output and "median of 2 paired runs" in result.output
    report = json.loads(out.read_text())
    row = report["rows"][0]
    two = report["rows"][1]
    assert two["threads"] == 2 and len(two["ms_per_step_runs"]) == 2
    (speedup,) = report["speedups"]
    assert speedup["best"] == pytest.approx(row["ms_per_step"] / two["ms_per_step"])
    # two fresh-process runs: the fastest is reported, the median lies between the runs
    runs = row["ms_per_step_runs"]
    assert len(runs) == 2 and row["ms_per_step"] == min(runs)
    assert min(runs) <= row["ms_per_step_median"] <= max(runs)
    assert row["threads"] == 1 and row["steps"] == 3 and row["particles"] > 250
    assert row["particle_steps_per_second"] > 0 and row["peak_rss_mb"] >= row["baseline_rss_mb"] > 0
    assert row["peak_rss_mb"] == max(row["peak_rss_mb_runs"]) and len(row["peak_rss_mb_runs"]) == 2
    assert row["bytes_per_particle"] == pytest.approx(
        (row["peak_rss_mb"] - row["baseline_rss_mb"]) * 2**20 / row["particles"])
    assert "bytes/particle" in result.output
    assert set(row["phase_ms_per_step"]) == set(PHASES)
    assert sum(row["phase_ms_per_step"].values()) <= row["ms_per_step"]
    bad = CliRunner().invoke(main, ["bench", "--source", "xdaf"])
    assert bad.exit_code == 2 and "allowed" in bad.output


def test_bench_rounds_interleave_configurations_and_pair_them(monkeypatch) -> None:
    # every round runs each size once per thread count before the next round starts, so
    # the runs a speed-up compares are neighbours in time; the speed-ups pair run k of
    # one thread count with run k of the other
    from mpsflow import bench

    calls = []
    times = iter([10.0, 6.0, 40.0, 20.0, 12.0, 5.0, 44.0, 24.0])
    peaks = iter([100.0, 90.0, 300.0, 310.0, 120.0, 80.0, 290.0, 330.0])

    def fake_run(size, threads, kwargs):
        calls.append((size, threads))
        peak = next(peaks)
        return {"particles": size, "threads": threads, "ms_per_step": next(times),
                "peak_rss_mb": peak, "baseline_rss_mb": 50.0,
                "bytes_per_particle": (peak - 50.0) * 2**20 / size}

    monkeypatch.setattr(bench, "_run_isolated", fake_run)
    rows = bench.bench_rounds([100, 400], [1, 2], repeat=2, steps=3)
    assert calls == [(100, 1), (100, 2), (400, 1), (400, 2)] * 2
    assert [(r["threads"], r["particles"]) for r in rows] == [(1, 100), (1, 400), (2, 100),
                                                              (2, 400)]
    assert rows[0]["ms_per_step_runs"] == [10.0, 12.0] and rows[0]["ms_per_step"] == 10.0
    assert rows[2]["ms_per_step_runs"] == [6.0, 5.0] and rows[2]["ms_per_step_median"] == 5.5
    # the times of the fastest run, the memory of the run with the highest peak
    assert rows[0]["peak_rss_mb_runs"] == [100.0, 120.0] and rows[0]["peak_rss_mb"] == 120.0
    assert rows[0]["bytes_per_particle"] == pytest.approx(70.0 * 2**20 / 100)
    assert rows[2]["peak_rss_mb"] == 90.0
    small, large = bench.thread_speedups(rows)
    assert small["particles"] == 100 and small["best"] == pytest.approx(10.0 / 5.0)
    assert small["paired"] == pytest.approx([10.0 / 6.0, 12.0 / 5.0])
    assert small["paired_median"] == pytest.approx((10.0 / 6.0 + 12.0 / 5.0) / 2)
    assert large["paired"] == pytest.approx([2.0, 44.0 / 24.0])
    assert "2 threads against 1: 2.00x" in bench.speedup_lines(rows)[0]
    with pytest.raises(ValueError, match="repeat"):
        bench.bench_rounds([100], [1], repeat=0)


def test_bench_continues_a_checkpoint(tmp_path: Path) -> None:
    # --checkpoint times steps that continue a saved run (its particles, time and
    # configuration), not the case's initial state; a file that is no checkpoint fails
    # in one line
    from click.testing import CliRunner

    from mpsflow.cases import case_config
    from mpsflow.cli import main
    from mpsflow.simulation import Simulation

    sim = Simulation(case_config("dam-break", {"particles.target_count": 300,
                                               "numerics.source": "bdaf"}))
    for _ in range(4):
        sim.step()
    saved = tmp_path / "checkpoint.npz"
    sim.save_checkpoint(saved)
    out = tmp_path / "bench.json"
    result = CliRunner().invoke(main, ["bench", "--checkpoint", str(saved), "--threads", "1",
                                       "--steps", "2", "--warmup", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    row = json.loads(out.read_text())["rows"][0]
    assert row["particles"] == sim.state.n and row["source"] == "bdaf"
    assert row["start_time"] > sim.time  # after the checkpoint's time and the warm-up step
    assert row["checkpoint"] == str(saved)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a checkpoint")
    bad = CliRunner().invoke(main, ["bench", "--checkpoint", str(junk)])
    assert bad.exit_code != 0 and "not a readable checkpoint" in bad.output
    assert "Traceback" not in bad.output


def test_cpu_time_study_writes_table_and_does_not_repeat(tmp_path: Path) -> None:
    from mpsflow.io import read_csv
    from mpsflow.studies import run_study

    files = run_study("cpu-time", tmp_path, reduced=True)
    assert {f.name for f in files} == {"table_cpu_time.md", "table_cpu_time.csv"}
    table = read_csv(tmp_path / "table_cpu_time.csv")
    assert sorted(table["source"]) == ["bdaf", "ddaf", "pnd", "sdaf"]
    assert np.all(table["cpu_s_per_10_steps"] > 0) and np.all(table["solve_ms"] > 0)
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "rows").iterdir()}
    run_study("cpu-time", tmp_path, reduced=True)
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "rows").iterdir()} == stamps
