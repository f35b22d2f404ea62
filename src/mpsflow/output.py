"""The results folder of a run, written by a :class:`ResultsWriter` callback.

Layout of ``out_dir``::

    config.toml         the fully resolved configuration (rerun it to reproduce the run)
    run.pvd             ParaView series of the frames
    frames/frame_NNNNNN.vtu
    probes.csv          probe time series (one row per probe interval)
    steps.csv           per-step diagnostics: t, dt, PPE iterations and residual, counts
    summary.json        run summary (counts, steps, wall time, throughput, phase times,
                        health events, status)
    checkpoint.npz      the latest checkpoint (mpsflow run --resume DIR continues from it)
    run.log             configuration summary, versions, per-frame diagnostics, events

Every file is written atomically, so a killed run leaves complete files only.
Checkpoints are written every ``output.checkpoint_interval`` of simulated time, at
the end of the run, when the run is interrupted, and (holding the last good state)
when a health check stops it; the writer's own schedule (frames, step table) goes
into them as the ``writer`` component. The writer reads a simulation through
:class:`RunView` only: this module does not import :mod:`mpsflow.simulation`.
"""

from __future__ import annotations

import logging
import platform
import re
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from . import __version__, io
from .checkpoint import CHECKPOINT_NAME, Snapshot
from .config import CaseConfig, ConfigError, to_dict
from .health import HealthMonitor, SimulationError
from .particles import FLUID, ParticleState
from .probes import ProbeRecorder
from .stateful import Entry, StateError, entry

if TYPE_CHECKING:
    from .integrator import StepInfo

#: Columns of steps.csv.
STEP_COLUMNS: tuple[str, ...] = (
    "step", "time", "dt", "ppe_iterations", "ppe_residual", "ppe_converged", "unknowns",
    "surface", "isolated", "collisions", "fluid", "lost",
)

#: Files whose presence marks a folder as holding a run.
RUN_MARKERS: tuple[str, ...] = ("config.toml", "summary.json", "run.pvd")

#: Name of the run log in a results folder.
LOG_NAME: str = "run.log"

#: Logger of run-time messages (the CLI shows WARNING and, with --verbose, INFO).
logger = logging.getLogger("mpsflow.run")
logger.addHandler(logging.NullHandler())

#: The name of every frame in a results folder (``frames/frame_NNNNNN.vtu``).
_FRAME_NAME = re.compile(r"frames/frame_\d{6}\.vtu")


class RunView(Protocol):
    """What a results writer reads of a running simulation
    (:class:`~mpsflow.simulation.Simulation` is one)."""

    @property
    def config(self) -> CaseConfig: ...
    @property
    def state(self) -> ParticleState: ...
    @property
    def scheme(self) -> Any: ...  # the step's scheme: its lattice's particle mass
    @property
    def spacing(self) -> float: ...
    @property
    def time(self) -> float: ...
    @property
    def step_count(self) -> int: ...
    @property
    def lost(self) -> int: ...
    @property
    def initial_counts(self) -> dict[str, int]: ...
    @property
    def health(self) -> HealthMonitor: ...
    @property
    def probes(self) -> ProbeRecorder: ...
    @property
    def last_good(self) -> Snapshot | None: ...
    @property
    def stop_requested(self) -> str | None: ...
    @property
    def resume_dir(self) -> Path | None: ...
    @property
    def resume_writer_state(self) -> Mapping[str, np.ndarray]: ...
    def snapshot(self) -> Snapshot: ...
    def checkpoint_arrays(self, snapshot: Snapshot | None = None,
                          extra: Mapping[str, Mapping[str, Entry]] | None = None
                          ) -> dict[str, np.ndarray]: ...


class RunOutcome(Protocol):
    """What a results writer reads of a run's result
    (:class:`~mpsflow.simulation.RunResult` is one)."""

    @property
    def summary(self) -> dict[str, Any]: ...
    @property
    def status(self) -> str: ...


def kinetic_energy(sim: RunView) -> float:
    """Kinetic energy of the fluid, sum 0.5 m |u|^2 (J; per metre of depth in 2D)."""
    v = sim.state.velocity[sim.state.kind == FLUID]
    return 0.5 * sim.scheme.lattice.mass * float(np.einsum("ij,ij->", v, v))


def environment() -> dict[str, str]:
    """Versions of mpsflow and its numerical dependencies, and the platform."""
    import numba
    import scipy

    return {
        "mpsflow": __version__, "python": platform.python_version(), "numpy": np.__version__,
        "numba": numba.__version__, "scipy": scipy.__version__, "platform": platform.platform(),
        "numba_threads": str(numba.get_num_threads()),
    }


class RunLog:
    """The lines of ``run.log``, kept in memory and rewritten atomically on :meth:`flush`."""

    def __init__(self, path: Path, lines: list[str] | None = None) -> None:
        self.path = path
        self.lines: list[str] = list(lines or [])

    def add(self, text: str, level: int = logging.INFO) -> None:
        """Append one line (stamped with the wall-clock time) and pass it to :data:`logger`."""
        self.lines.append(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text}")
        logger.log(level, text)

    def flush(self) -> None:
        """Write the log file (atomically)."""
        io.atomic_write_text(self.path, "\n".join(self.lines) + "\n")


def frame_line(sim: RunView, frame: int, info: StepInfo | None) -> str:
    """The per-frame diagnostics line of run.log."""
    solver = (f"dt {info.dt:.4g} s, PPE {info.iterations} it, residual {info.residual:.3g}"
              if info is not None else "initial state")
    return (f"frame {frame}: step {sim.step_count}, t = {sim.time:.6g} s, {solver}, "
            f"kinetic energy {kinetic_energy(sim):.6g} J, fluid {sim.state.count(FLUID)}, "
            f"particles {sim.state.n}, lost {sim.lost}")


def results_writer(sim: RunView, out_dir: str | Path | None = None, overwrite: bool = False
                   ) -> ResultsWriter:
    """The writer of ``sim``'s results into ``out_dir``, by default the folder ``sim``
    was resumed from; into that folder it continues the run there (its entries of the
    checkpoint, ``sim.resume_writer_state``). ``overwrite`` lets it replace another run."""
    if isinstance(out_dir, str) and not out_dir.strip():  # Path("") would be the current folder
        raise ConfigError(f"out_dir {out_dir!r}: empty; give a folder",
                          cli=f"--out {out_dir!r}: empty; give a folder")
    target = Path(out_dir) if out_dir is not None else sim.resume_dir
    if target is None:
        raise ValueError("no results folder: give out_dir (the simulation was not resumed)")
    resuming = sim.resume_dir is not None and target.resolve() == sim.resume_dir.resolve()
    return ResultsWriter(target, overwrite=overwrite,
                         resume=sim.resume_writer_state if resuming else None)


class ResultsWriter:
    """Writes configuration, frames, probes, steps, log, checkpoints and summary into ``out_dir``.

    With ``resume`` (its entries of a checkpoint, :meth:`state`; see
    :meth:`Simulation.resume <mpsflow.simulation.Simulation.resume>`) the writer continues
    the run already in ``out_dir``: it keeps the frames and step rows up to the
    checkpoint and appends to them.
    """

    def __init__(self, out_dir: str | Path, overwrite: bool = False,
                 resume: Mapping[str, np.ndarray] | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.overwrite = overwrite
        self.resume = resume
        self.frames: list[tuple[float, str]] = []
        self.steps: dict[str, list[float]] = {name: [] for name in STEP_COLUMNS}
        self.next_frame = 0.0
        self.next_checkpoint = np.inf
        self.log = RunLog(self.out_dir / LOG_NAME)
        self._events_logged = 0
        self._last_info: StepInfo | None = None
        self._committed: tuple[int, int, int, float, float] = (0, 0, 0, 0.0, np.inf)

    # -- hooks -------------------------------------------------------------------------
    def start(self, sim: RunView) -> None:
        """Create the folder (refusing one that holds another run) and write frame 0.

        When resuming, restore the frame list and step table of the checkpoint instead.
        """
        out = self.out_dir
        if out.exists() and not out.is_dir():
            raise ConfigError(f"out_dir {str(out)!r}: exists and is not a folder",
                              cli=f"--out {str(out)!r}: exists and is not a folder")
        if self.resume is None and not self.overwrite and any(
                (out / m).exists() for m in RUN_MARKERS):
            why = "folder holds another run; choose another folder or pass"
            raise ConfigError(f"out_dir {str(out)!r}: {why} overwrite=True",
                              cli=f"--out {str(out)!r}: {why} --overwrite")
        (out / "frames").mkdir(parents=True, exist_ok=True)
        io.write_toml(out / "config.toml", to_dict(sim.config))
        interval = sim.config.output.checkpoint_interval
        if self.resume is None:
            self._log_header(sim)
            self._write_frame(sim, None)
            self.next_frame = sim.time + sim.config.output.frame_interval
            self.next_checkpoint = sim.time + interval if interval > 0 else np.inf
        else:
            self._restore(sim)
        self._events_logged = len(sim.health.events)
        self._commit(sim)
        if self.resume is None:  # replaces the checkpoint of an overwritten run
            self._write_checkpoint(sim, sim.snapshot())
        self.log.flush()

    def after_step(self, sim: RunView, info: StepInfo) -> None:
        """Log the step; write a frame (and refresh the CSVs) when a frame time is reached;
        write a checkpoint when a checkpoint time is reached."""
        row = (sim.step_count, sim.time, info.dt, info.iterations, info.residual,
               int(info.converged), info.unknowns, info.surface, info.isolated, info.collisions,
               sim.state.count(FLUID), sim.lost)
        for name, value in zip(STEP_COLUMNS, row, strict=True):
            self.steps[name].append(value)
        self._last_info = info
        self._log_events(sim)
        wrote = self._maybe_frame(sim, info)
        interval = sim.config.output.checkpoint_interval
        due = sim.time >= self.next_checkpoint - 1e-9 * max(interval, 1.0)
        if due:
            while self.next_checkpoint <= sim.time + 1e-9 * interval:
                self.next_checkpoint += interval
        self._commit(sim)
        if due:
            if not wrote:
                self._write_tables(sim)
            self._write_checkpoint(sim, sim.snapshot())
            self.log.flush()

    def finish(self, sim: RunView, result: RunOutcome) -> None:
        """Write the last frame (unless interrupted), the tables, a checkpoint and the summary."""
        self._log_events(sim)
        if result.status == "completed" and (not self.frames or self.frames[-1][0] < sim.time):
            self._write_frame(sim, self._last_info)
        self._commit(sim)
        self._write_tables(sim)
        self._write_checkpoint(sim, sim.snapshot())
        s = result.summary
        if result.status == "interrupted":
            self.log.add(f"interrupted ({sim.stop_requested}) at step {sim.step_count}, "
                         f"t = {sim.time:.6g} s; checkpoint written; resume with: "
                         f"mpsflow run --resume {self.out_dir}", logging.WARNING)
        else:
            self.log.add(f"completed: {s['steps']} steps to t = {s['simulated_time']:.6g} s "
                         f"in {s['wall_time']:.3f} s wall, "
                         f"{s['particle_steps_per_second']:.4g} particle-steps/s")
        self._write_summary(result)
        self.log.flush()

    def abort(self, sim: RunView, error: BaseException, result: RunOutcome) -> None:
        """A health check failed (or a hard interrupt): save the last good state.

        Writes a checkpoint of ``sim.last_good`` (the state before the failing step),
        the tables up to that step, the log and the summary with the health events.
        """
        self._log_events(sim)
        snap = sim.last_good
        if not isinstance(error, SimulationError) and self._committed[0] == sim.step_count:
            # a hard interrupt after this writer finished the step: the current state is good
            snap = sim.snapshot()
        if snap is not None and snap.step == self._committed[0]:
            self._rollback()
            self._write_checkpoint(sim, snap)
            saved = f"last good state (step {snap.step}, t = {snap.time:.6g} s) saved"
        else:
            saved = "no checkpoint written"
        self._write_tables(sim)
        message = str(error) or type(error).__name__
        self.log.add(f"stopped: {message}; {saved}", logging.ERROR)
        summary = dict(result.summary)
        summary["stop_reason"] = message
        self._write_summary(result, summary)
        self.log.flush()

    # -- helpers -------------------------------------------------------------------------
    def _commit(self, sim: RunView) -> None:
        """Remember the writer state that belongs to the end of the current step."""
        self._committed = (sim.step_count, len(self.steps["step"]), len(self.frames),
                           self.next_frame, self.next_checkpoint)

    def _rollback(self) -> None:
        """Drop step rows and frames after the last committed step (a partial after_step)."""
        _, rows, frames, self.next_frame, self.next_checkpoint = self._committed
        for values in self.steps.values():
            del values[rows:]
        del self.frames[frames:]

    def state(self) -> dict[str, np.ndarray]:
        """The writer's schedule at the end of the last step it finished: frame times and
        names, next frame and checkpoint times, the step table (``steps.<column>``)."""
        _, rows, frames, next_frame, next_checkpoint = self._committed
        data = {
            "frame_times": np.array([t for t, _ in self.frames[:frames]], dtype=float),
            "frame_names": np.array([n for _, n in self.frames[:frames]], dtype=str),
            "next_frame": np.array(next_frame),
            "next_checkpoint": np.array(next_checkpoint),
        }
        for name, values in self.steps.items():
            data[f"steps.{name}"] = np.asarray(values[:rows], dtype=float)
        return data

    def _load(self, sim: RunView) -> None:
        """Take the schedule of ``self.resume`` (what :meth:`state` returned; a checkpoint
        without it, such as :meth:`~mpsflow.simulation.Simulation.save_checkpoint`'s,
        starts with no frames and rows), checked: one time per frame name, names of
        frames in ``frames/``, frame times rising to at most the checkpoint's time, one
        length of every step column, the steps numbered one by one up to the checkpoint's
        step, their times finite and rising to at most its time, whole counts >= 0."""
        state: dict[str, Any] = {
            "frame_times": np.zeros(0), "frame_names": np.zeros(0, dtype=str),
            "next_frame": sim.time, "next_checkpoint": np.inf,
            **{f"steps.{name}": np.zeros(0) for name in STEP_COLUMNS}, **(self.resume or {})}
        times = entry(state, "frame_times", np.float64, (None,), low=0.0, high=sim.time,
                      finite=True)
        if np.any(np.diff(times) < 0.0):
            raise StateError("frame_times", "holds times that do not rise")
        names = entry(state, "frame_names", str, times.shape).tolist()
        if not all(_FRAME_NAME.fullmatch(n) for n in names):
            raise StateError("frame_names", "holds a name that is no frames/frame_NNNNNN.vtu")
        self.frames = list(zip(times.tolist(), names, strict=True))
        self.next_frame = float(entry(state, "next_frame", np.float64, low=0.0, finite=True))
        self.next_checkpoint = float(entry(state, "next_checkpoint", np.float64, low=0.0,
                                           nan=False))
        rows = entry(state, "steps.step", np.float64, (None,)).shape
        columns = {name: entry(state, f"steps.{name}", np.float64, rows,
                               low=0.0 if name in _INT_COLUMNS else None,
                               finite=name in _INT_COLUMNS or name in ("time", "dt"))
                   for name in STEP_COLUMNS}
        for name in _INT_COLUMNS:
            if np.any(columns[name] != np.round(columns[name])):
                raise StateError(f"steps.{name}", "holds a count that is not a whole number")
        step, t = columns["step"], columns["time"]
        if step.size and (np.any(np.diff(step) != 1.0) or step[-1] != sim.step_count):
            raise StateError("steps.step", f"does not number the steps one by one up to the "
                             f"checkpoint's step {sim.step_count}")
        if np.any(np.diff(t) < 0.0) or np.any(t > sim.time) or np.any(t < 0.0):
            raise StateError("steps.time", f"holds times that do not rise to at most the "
                             f"checkpoint's time {sim.time:.6g} s")
        for name, values in columns.items():
            self.steps[name] = (values.astype(np.int64).tolist() if name in _INT_COLUMNS
                                else values.tolist())

    def _restore(self, sim: RunView) -> None:
        try:
            self._load(sim)
        except StateError as exc:
            raise ConfigError(f"checkpoint {str(self.out_dir / CHECKPOINT_NAME)!r}: incomplete "
                              f"or damaged, cannot resume ({exc.within('writer')})") from None
        interval = sim.config.output.checkpoint_interval
        if not np.isfinite(self.next_checkpoint) and interval > 0:
            self.next_checkpoint = sim.time + interval
        old = self.out_dir / LOG_NAME
        self.log.lines = old.read_text().splitlines() if old.exists() else []
        self.log.add(f"resumed from {CHECKPOINT_NAME} at step {sim.step_count}, "
                     f"t = {sim.time:.6g} s (end time {sim.config.time.end_time:g} s); "
                     + ", ".join(f"{k} {v}" for k, v in environment().items()))
        if not self.frames:
            self._write_frame(sim, None)
        io.write_pvd(self.out_dir / "run.pvd", self.frames)  # before frames are deleted
        self._write_tables(sim)
        # leftovers of the interrupted process: temporary files and frames after the checkpoint
        for folder in (self.out_dir, self.out_dir / "frames"):
            for tmp in folder.glob(".*.tmp-*"):
                tmp.unlink(missing_ok=True)
        kept = {Path(n).name for _, n in self.frames}
        for frame in (self.out_dir / "frames").glob("frame_*.vtu"):
            if frame.name not in kept:
                frame.unlink()

    def _log_header(self, sim: RunView) -> None:
        c = sim.config
        self.log.lines = []
        self.log.add("mpsflow run: " + ", ".join(f"{k} {v}" for k, v in environment().items()))
        self.log.add(
            f"case {c.name}: source {c.numerics.source}, laplacian {c.numerics.laplacian}, "
            f"gradient {c.numerics.gradient}, density {c.numerics.density_model}, "
            f"l0 = {sim.spacing:g} m, particles {sim.state.n} (fluid "
            f"{sim.initial_counts['fluid']}, wall {sim.initial_counts['wall']}, dummy "
            f"{sim.initial_counts['dummy']}), end time {c.time.end_time:g} s, dt_max "
            f"{c.time.dt_max:g} s, solver {c.solver.method}/{c.solver.preconditioner} "
            f"rtol {c.solver.rtol:g}")
        h = sim.health
        self.log.add(f"health: max_speed {h.max_speed} m/s, dt_min {h.dt_min} s, "
                     f"max_lost_fraction {h.max_lost_fraction}, ppe_unconverged "
                     f"{h.ppe_unconverged} after {h.max_unconverged_steps} steps")

    def _log_events(self, sim: RunView) -> None:
        events = sim.health.events
        for event in events[self._events_logged:]:
            if not event.fatal:
                self.log.add(f"warning ({event.kind}): {event.message}", logging.WARNING)
        self._events_logged = len(events)

    def _maybe_frame(self, sim: RunView, info: StepInfo) -> bool:
        interval = sim.config.output.frame_interval
        if interval <= 0.0 or sim.time < self.next_frame - 1e-9 * max(interval, 1.0):
            return False
        self._write_frame(sim, info)
        while self.next_frame <= sim.time + 1e-9 * interval:
            self.next_frame += interval
        self._write_tables(sim)
        self.log.flush()
        return True

    def _write_frame(self, sim: RunView, info: StepInfo | None) -> None:
        name = f"frames/frame_{len(self.frames):06d}.vtu"
        io.write_frame(self.out_dir / name, sim.state, sim.time)
        self.frames.append((sim.time, name))
        io.write_pvd(self.out_dir / "run.pvd", self.frames)
        self.log.add(frame_line(sim, len(self.frames) - 1, info))

    def _write_tables(self, sim: RunView) -> None:
        if sim.probes.active:
            io.write_csv(self.out_dir / "probes.csv", sim.probes.columns())
        io.write_csv(self.out_dir / "steps.csv",
                     {name: np.asarray(values) for name, values in self.steps.items()})

    def _write_checkpoint(self, sim: RunView, snap: Snapshot) -> None:
        io.write_checkpoint(self.out_dir / CHECKPOINT_NAME,
                            sim.checkpoint_arrays(snap, {"writer": self.state()}))

    def _write_summary(self, result: RunOutcome, summary: dict | None = None) -> None:
        summary = dict(result.summary if summary is None else summary)
        summary["frames"] = len(self.frames)
        if result.status != "completed":
            summary["resume"] = f"mpsflow run --resume {self.out_dir}"
        io.write_json(self.out_dir / "summary.json", summary)


#: Integer columns of steps.csv.
_INT_COLUMNS: frozenset[str] = frozenset(
    {"step", "ppe_iterations", "ppe_converged", "unknowns", "surface", "isolated",
     "collisions", "fluid", "lost"})
