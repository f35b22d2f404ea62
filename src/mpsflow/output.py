"""The results folder of a run, written by a :class:`ResultsWriter` callback.

Layout of ``out_dir``::

    config.toml         the fully resolved configuration (rerun it to reproduce the run)
    run.pvd             ParaView series of the frames
    frames/frame_NNNNNN.vtu
    probes.csv          probe time series (one row per probe interval)
    steps.csv           per-step diagnostics: t, dt, PPE iterations and residual, counts
    summary.json        run summary (counts, steps, wall time, throughput, phase times)

Every file is written atomically, so a killed run leaves complete files only.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import io
from .config import ConfigError, to_dict
from .particles import FLUID

if TYPE_CHECKING:
    from .integrator import StepInfo
    from .simulation import RunResult, Simulation

#: Columns of steps.csv.
STEP_COLUMNS: tuple[str, ...] = (
    "step", "time", "dt", "ppe_iterations", "ppe_residual", "ppe_converged", "unknowns",
    "surface", "isolated", "collisions", "fluid", "lost",
)

#: Files whose presence marks a folder as holding a run.
RUN_MARKERS: tuple[str, ...] = ("config.toml", "summary.json", "run.pvd")


class ResultsWriter:
    """Writes configuration, frames, probes and summary of a run into ``out_dir``."""

    def __init__(self, out_dir: str | Path, overwrite: bool = False) -> None:
        self.out_dir = Path(out_dir)
        self.overwrite = overwrite
        self.frames: list[tuple[float, str]] = []
        self.steps: dict[str, list[float]] = {name: [] for name in STEP_COLUMNS}
        self.next_frame = 0.0

    def start(self, sim: Simulation) -> None:
        """Create the folder (refusing one that holds another run) and write frame 0."""
        out = self.out_dir
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {str(out)!r}: exists and is not a folder")
        if not self.overwrite and any((out / m).exists() for m in RUN_MARKERS):
            raise ConfigError(f"--out {str(out)!r}: folder holds another run; choose another "
                              "folder or pass --overwrite")
        (out / "frames").mkdir(parents=True, exist_ok=True)
        io.write_toml(out / "config.toml", to_dict(sim.config))
        self._write_frame(sim)
        self.next_frame = sim.time + sim.config.output.frame_interval

    def after_step(self, sim: Simulation, info: StepInfo) -> None:
        """Log the step; write a frame (and refresh the CSVs) when a frame time is reached."""
        row = (sim.step_count, sim.time, info.dt, info.iterations, info.residual,
               int(info.converged), info.unknowns, info.surface, info.isolated, info.collisions,
               sim.state.count(FLUID), sim.lost)
        for name, value in zip(STEP_COLUMNS, row, strict=True):
            self.steps[name].append(value)
        self._maybe_frame(sim)

    def finish(self, sim: Simulation, result: RunResult) -> None:
        """Write the last frame, the probe CSV and the summary."""
        if not self.frames or self.frames[-1][0] < sim.time:
            self._write_frame(sim)
        self._write_tables(sim)
        summary = dict(result.summary)
        summary["frames"] = len(self.frames)
        io.write_json(self.out_dir / "summary.json", summary)

    def _maybe_frame(self, sim: Simulation) -> None:
        interval = sim.config.output.frame_interval
        if interval <= 0.0 or sim.time < self.next_frame - 1e-9 * max(interval, 1.0):
            return
        self._write_frame(sim)
        while self.next_frame <= sim.time + 1e-9 * interval:
            self.next_frame += interval
        self._write_tables(sim)

    def _write_frame(self, sim: Simulation) -> None:
        name = f"frames/frame_{len(self.frames):06d}.vtu"
        io.write_frame(self.out_dir / name, sim.state, sim.time)
        self.frames.append((sim.time, name))
        io.write_pvd(self.out_dir / "run.pvd", self.frames)

    def _write_tables(self, sim: Simulation) -> None:
        if sim.probes.names:
            io.write_csv(self.out_dir / "probes.csv", sim.probes.columns())
        io.write_csv(self.out_dir / "steps.csv",
                     {name: np.asarray(values) for name, values in self.steps.items()})
