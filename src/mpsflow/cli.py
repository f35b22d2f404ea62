"""Command-line interface: a thin layer over :mod:`mpsflow.cases` and :class:`Simulation`.

Every user error (configuration, unknown case, unwritable folder) ends with
one line ``error: ...`` on stderr and exit status 2; a run stopped by a health
check (non-finite values, a particle too fast, dt collapse, fluid lost, PPE not
converging) ends with one line ``error: ...`` and exit status 3; an interrupted
run (SIGINT, SIGTERM) finishes its step, writes a checkpoint and ends with exit
status 130 and a line saying how to resume; Ctrl-C before a run starts (while the
modules load, say) ends with ``error: interrupted`` and status 130.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _interrupted_at_start(signum: int, frame: Any) -> None:
    """SIGINT before a command runs (while the modules load): one line, status 130. Nothing
    is lost; a KeyboardInterrupt raised there could be swallowed by an import callback."""
    os.write(2, b"error: interrupted\n")
    os._exit(130)


# the mpsflow command (not a program importing this module): from here until a command
# runs, before the slow imports below (numba, scipy), Ctrl-C ends in one line
if __name__ == "__main__" or Path(sys.argv[0]).name == "mpsflow":
    signal.signal(signal.SIGINT, _interrupted_at_start)

import click  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import (  # noqa: E402
    BarColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table  # noqa: E402

from . import __version__  # noqa: E402
from .cases import CASES, case_config  # noqa: E402
from .compiled import clear_stale_cache  # noqa: E402
from .config import (  # noqa: E402
    ConfigError,
    apply_overrides,
    load_toml,
    parse_override,
    to_dict,
    validate_config,
)
from .integrator import PHASES  # noqa: E402
from .memory import keep_freed_memory  # noqa: E402
from .methods import REGISTRIES, SOURCE_TERMS  # noqa: E402
from .output import RUN_MARKERS, results_writer  # noqa: E402
from .output import logger as run_logger  # noqa: E402
from .simulation import RunResult, Simulation, SimulationError  # noqa: E402
from .warmup import compile_worker  # noqa: E402

console = Console(stderr=True)


def _fail(message: str, status: int = 2) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(status)


def _os_error(exc: OSError) -> str:
    """One line for a failed file operation: the file, then the reason."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    return f"{exc.filename}: {reason}" if exc.filename else reason


def _path(value: str | None, option: str) -> Path | None:
    """The path given to ``option``; an empty one (which would be the current folder) is
    refused."""
    if value is None:
        return None
    if not value.strip():
        raise ConfigError(f"{option} {value!r}: empty; give a path")
    return Path(value)


class _Commands(click.Group):
    """mpsflow's command group: its commands get Python's own SIGINT handler back, and a
    Ctrl-C that no command handles (before a run starts, say) ends in one line and status
    130, not click's "Aborted!"."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            if signal.getsignal(signal.SIGINT) is _interrupted_at_start:
                signal.signal(signal.SIGINT, signal.default_int_handler)  # commands handle it
            return super().invoke(ctx)
        except KeyboardInterrupt:
            _fail("interrupted", status=130)


def _load(case: str, settings: tuple[str, ...]) -> Any:
    """Validated configuration of a built-in case name or a TOML file, with --set overrides."""
    if case in CASES:
        return case_config(case, list(settings))
    path = Path(case)
    if path.suffix == ".toml" or path.exists():
        data = load_toml(path)
        return validate_config(apply_overrides(data, list(settings)) if settings else data)
    raise ConfigError(f"unknown case {case!r}; built-in cases: {', '.join(CASES)} "
                      "(or give a .toml file)")


def _default_out(name: str, source: str) -> Path:
    base = Path("results") / f"{name}-{source}"
    out, k = base, 2
    while any((out / m).exists() for m in RUN_MARKERS):
        out, k = base.with_name(f"{base.name}-{k}"), k + 1
    return out


class ProgressDisplay:
    """Run callback that shows a rich progress bar: simulated time, step, dt, PPE iterations."""

    def __init__(self, end_time: float) -> None:
        self.end_time = end_time
        self.progress = Progress(
            TextColumn("[bold]t = {task.fields[t]:.4f} s"), BarColumn(),
            TextColumn("step {task.fields[step]}  dt {task.fields[dt]:.2e} s  "
                       "PPE it {task.fields[it]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=console, transient=False)
        self.task = self.progress.add_task("run", total=end_time, t=0.0, step=0, dt=0.0, it=0)
        self._last = 0.0

    def start(self, sim: Simulation) -> None:
        self.progress.start()

    def after_step(self, sim: Simulation, info: Any) -> None:
        now = time.perf_counter()
        if now - self._last > 0.1:
            self._last = now
            self.progress.update(self.task, completed=sim.time, t=sim.time, step=sim.step_count,
                                 dt=info.dt, it=info.iterations)

    def finish(self, sim: Simulation, result: RunResult) -> None:
        self.progress.update(self.task, completed=sim.time, t=sim.time, step=sim.step_count)
        self.progress.stop()

    def abort(self, sim: Simulation, error: BaseException, result: RunResult) -> None:
        self.progress.stop()


@contextmanager
def _stop_on_signals(sim: Simulation) -> Iterator[None]:
    """SIGINT / SIGTERM ask ``sim`` to stop after the current step; a second one aborts."""

    def handler(signum: int, frame: Any) -> None:
        if sim.stop_requested is not None:
            raise KeyboardInterrupt
        sim.request_stop(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextmanager
def _console_log(quiet: bool, verbose: bool) -> Iterator[None]:
    """Show run-log lines on the console: warnings by default, every line with --verbose."""
    if quiet:
        yield
        return
    from rich.logging import RichHandler

    handler = RichHandler(console=console, show_time=False, show_path=False, markup=False)
    handler.setLevel(logging.INFO if verbose else logging.WARNING)
    handler.addFilter(lambda record: record.levelno < logging.ERROR)  # errors: one line below
    level = run_logger.level
    run_logger.addHandler(handler)
    run_logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        run_logger.removeHandler(handler)
        run_logger.setLevel(level)


def _print_summary(result: RunResult) -> None:
    s = result.summary
    console.print(
        f"[bold]{s['case']}[/] ({s['source']}): {s['steps']} steps to "
        f"t = {s['simulated_time']:.4g} s"
        f" in {s['wall_time']:.2f} s wall, {s['particle_steps_per_second']:,.0f} particle-steps/s, "
        f"{s['particles_final']['total']} particles ({s['particles_lost']} lost), "
        f"PPE iterations mean {s['ppe_iterations_mean']:.1f} / max {s['ppe_iterations_max']}")
    table = Table("phase", "seconds", "share", title="time per phase")
    total = sum(s["phase_seconds"].values()) or 1.0
    for name in PHASES:
        sec = s["phase_seconds"][name]
        table.add_row(name, f"{sec:.3f}", f"{100 * sec / total:.1f} %")
    console.print(table)
    if result.out_dir is not None:
        console.print(f"results: {result.out_dir} (open run.pvd in ParaView; probes.csv; "
                      "summary.json)")


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mpsflow")
def main() -> None:
    """mpsflow: MPS simulation of incompressible free-surface flow."""
    # The process-wide settings of the command line, which importing mpsflow leaves alone:
    clear_stale_cache()  # kernels cached from older sources are compiled afresh
    keep_freed_memory()  # the steps' large arrays reuse freed memory (mpsflow.memory)


@main.command()
@click.argument("case", required=False)
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="override any option, e.g. --set numerics.source=ddaf (repeatable)")
@click.option("--out", "out_dir", type=click.Path(), default=None,
              help="results folder (default: results/<case>-<source>, numbered if taken)")
@click.option("--overwrite", is_flag=True, help="allow writing into a folder holding a run")
@click.option("--resume", "resume_dir", type=click.Path(), default=None,
              metavar="DIR", help="continue the run in results folder DIR from its checkpoint "
              "(--set may change time.end_time, output.* and health.*)")
@click.option("--quiet", "-q", is_flag=True, help="no progress bar, summary or warnings")
@click.option("--verbose", "-v", is_flag=True, help="also print the run log's per-frame lines")
def run(case: str | None, settings: tuple[str, ...], out_dir: str | None, overwrite: bool,
        resume_dir: str | None, quiet: bool, verbose: bool) -> None:
    """Run CASE: a built-in case name (see `mpsflow cases`) or a TOML case file.

    With --resume DIR (and no CASE), continue the run in DIR from its checkpoint.
    """
    out: Path | None = None
    sim: Simulation | None = None
    # numpy's RuntimeWarnings (an overflow in a sum, say) would add lines to the one line
    # an error ends with; the health checks report what such arithmetic leads to
    warnings.simplefilter("ignore", RuntimeWarning)
    with compile_worker():  # cold cache: a second process compiles from the far end
        try:
            if resume_dir is not None:
                if case is not None or out_dir is not None:
                    raise ConfigError("--resume DIR continues the run in DIR: give no CASE and "
                                      "no --out")
                out = _path(resume_dir, "--resume")
                sim = Simulation.resume(out, list(settings))
            elif case is None:
                raise ConfigError("give a CASE (see `mpsflow cases`) or --resume DIR")
            else:
                given = _path(out_dir, "--out")
                config = _load(case, settings)
                sim = Simulation(config)
                out = given if given is not None else _default_out(config.name,
                                                                   config.numerics.source)
            callbacks = [] if quiet else [ProgressDisplay(sim.config.time.end_time)]
            if not quiet:
                what = (f"resuming at step {sim.step_count}, t = {sim.time:.6g} s"
                        if resume_dir is not None else "")
                console.print(f"{sim.config.name}: {sim.state.n} particles "
                              f"({sim.initial_counts['fluid']} fluid), l0 = {sim.spacing:g} m, "
                              f"source {sim.config.numerics.source}, output {out} {what}".rstrip())
            writer = results_writer(sim, out, overwrite)
            with _console_log(quiet, verbose), _stop_on_signals(sim):
                result = sim.run(writer=writer, callbacks=callbacks)
        except ConfigError as exc:
            _fail(exc.cli)
        except SimulationError as exc:
            snap = sim.last_good if sim is not None else None
            saved = (f"; last good state (step {snap.step}, t = {snap.time:.6g} s) saved: "
                     f"mpsflow run --resume {out}" if snap is not None and out is not None else "")
            _fail(f"{exc}{saved}", status=3)
        except OSError as exc:
            _fail(_os_error(exc))
        except MemoryError:
            _fail("out of memory: the case needs more memory than this machine has; use "
                  "fewer particles")
        except KeyboardInterrupt:
            saved = out is not None and (out / "checkpoint.npz").exists()
            _fail("interrupted" + (f"; last good state saved: mpsflow run --resume {out}"
                                   if saved else ""), status=130)
    if result.status == "interrupted":
        click.echo(f"interrupted ({sim.stop_requested}) at step {sim.step_count}, "
                   f"t = {sim.time:.6g} s; checkpoint saved in {out}; resume with: "
                   f"mpsflow run --resume {out}", err=True)
        sys.exit(130)
    if not quiet:
        _print_summary(result)


@main.command()
def cases() -> None:
    """List the built-in cases and every registered method component, with its options."""
    for name, info in CASES.items():
        click.echo(f"{name:14s} {info.description}")
    for registry in REGISTRIES:
        click.echo(f"\n{registry.kind}s ({registry.key}):")
        for name, component in registry.items():
            click.echo(f"  {name:10s} {component.description} [{component.citation}]")
            for _, opt in component.options():
                section = registry.key.split(".")[0]
                click.echo(f"  {'':10s}   {section}.{opt.key} = {opt.default!r} ({opt.unit}): "
                           f"{opt.description}")


@main.command("show-config")
@click.argument("case")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE", help="override an option")
def show_config(case: str, settings: tuple[str, ...]) -> None:
    """Print the full configuration of CASE as TOML (every option with its value)."""
    import tomli_w

    try:
        config = _load(case, settings)
    except ConfigError as exc:
        _fail(exc.cli)
    click.echo(tomli_w.dumps(to_dict(config)), nl=False)


def _times(text: str | None) -> list[float] | None:
    if not text:
        return None
    try:
        return [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ConfigError(f"--times {text!r}: expected comma-separated times in s, "
                          "e.g. 0.1,0.2") from None


_slice_y = click.option(
    "--slice-y", type=float, default=None, metavar="Y",
    help="3D runs: y (m) of the vertical slice, the particles within l0/2 of it drawn in "
    "x-z (default: the particle row nearest the middle)")


@main.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option("--field", default="pressure", show_default=True,
              help="particle colour: a frame field (pressure, pnd, divergence, source, "
              "density, surface) or speed")
@click.option("--times", default=None, metavar="T1,T2,...",
              help="snapshot times in s (nearest frames; default: 4 frames over the run)")
@click.option("--probe-field", "probe_fields", multiple=True, default=("pressure",),
              show_default=True, help="probe field to plot (repeatable): pressure, source, "
              "divergence, pnd, or with _nearest")
@click.option("--out", "out_dir", type=click.Path(), default=None,
              help="folder of the PNG files (default: RUN_DIR/plots)")
@_slice_y
def plot(run_dir: Path, field: str, times: str | None, probe_fields: tuple[str, ...],
         out_dir: str | None, slice_y: float | None) -> None:
    """Plot the probe series and particle snapshots of the run in RUN_DIR as PNG files
    (a 3D run: an oblique view and a vertical slice per snapshot)."""
    from . import plotting

    try:
        out = _path(out_dir, "--out")
        written = []
        if (run_dir / "probes.csv").exists():
            written += plotting.plot_probes(run_dir, probe_fields, out)
        written += plotting.plot_snapshots(run_dir, field, _times(times), out,
                                           slice_y=slice_y)
    except ConfigError as exc:
        _fail(exc.cli)
    except ValueError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(str(exc))
    for path in written:
        click.echo(str(path))


@main.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option("--field", default="pressure", show_default=True,
              help="particle colour: a frame field or speed")
@click.option("--fps", default=10, show_default=True, type=click.IntRange(1, 100),
              help="frames per second")
@click.option("--max-frames", default=200, show_default=True, type=click.IntRange(1),
              help="most frames in the GIF (evenly spread)")
@click.option("--out", "out_file", type=click.Path(), default=None,
              help="GIF file (default: RUN_DIR/run_<field>.gif)")
@_slice_y
def animate(run_dir: Path, field: str, fps: int, max_frames: int, out_file: str | None,
            slice_y: float | None) -> None:
    """Write a GIF animation of the frames of the run in RUN_DIR (a 3D run: of its
    vertical slice)."""
    from . import plotting

    try:
        path = plotting.animate(run_dir, field, _path(out_file, "--out"), fps=fps,
                                max_frames=max_frames, slice_y=slice_y)
    except (ValueError, OSError) as exc:
        _fail(str(exc))
    click.echo(str(path))


@main.command()
@click.argument("run_dir", type=click.Path(path_type=Path))
def info(run_dir: Path) -> None:
    """Print the summary of the run in RUN_DIR (configuration, speed, health events)."""
    from . import plotting

    try:
        lines = plotting.run_info(run_dir)
    except (ValueError, OSError) as exc:
        _fail(str(exc))
    click.echo("\n".join(lines))


@main.command()
@click.argument("name", required=False)
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="study folder (default: studies/<name>); rerunning resumes it")
@click.option("--reduced", is_flag=True, help="coarse, short version (minutes, for checks)")
@click.option("--workers", type=int, default=None,
              help="parallel runs in the process pool (default: all cores)")
@click.option("--experiment", type=click.Path(path_type=Path), default=None,
              help="measured data to overlay (dam-break-formulas: CSV time,pressure)")
@click.option("--cluster", metavar="ADDRESS", default=None,
              help="run on the dask.distributed scheduler at ADDRESS, or local:N "
              "(N single-threaded workers here); needs mpsflow[cluster]")
def study(name: str | None, out_dir: Path | None, reduced: bool, workers: int | None,
          experiment: Path | None, cluster: str | None) -> None:
    """Run (or resume) study NAME and write its figures and tables; no NAME lists the studies."""
    from .studies import STUDIES, run_study

    if name is None:
        for key, info in STUDIES.items():
            click.echo(f"{key:26s} {info.description}")
        return
    if name not in STUDIES:
        _fail(f"unknown study {name!r}; allowed: {', '.join(STUDIES)}")
    out = out_dir if out_dir is not None else Path("studies") / (
        name + ("-reduced" if reduced else ""))
    progress = Progress(TextColumn(f"[bold]{name}"), BarColumn(),
                        TextColumn("{task.completed}/{task.total} runs, "
                                   "{task.fields[running]} running  {task.fields[last]}"),
                        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                        console=console)
    task = progress.add_task("study", total=None, last="", running=0)

    def report(done: int, total: int, label: str) -> None:
        # the bar appears with the first run, so an error found before (an experiment
        # file, say) is the only line printed
        if not progress.live.is_started:
            progress.start()
        progress.update(task, completed=done, total=total, last=label)

    def running(count: int) -> None:
        progress.update(task, running=count)

    try:
        try:
            files = run_study(name, out, reduced=reduced, workers=workers, progress=report,
                              experiment=experiment, cluster=cluster, running=running)
        finally:
            if progress.live.is_started:
                progress.stop()
    except ConfigError as exc:
        _fail(exc.cli)
    except KeyboardInterrupt:
        _fail(f"interrupted; rerun the same command to resume ({out})", status=130)
    for path in files:
        click.echo(str(path))


@main.command()
@click.option("--sizes", default="5000,20000,100000", show_default=True,
              help="comma-separated particle counts")
@click.option("--threads", default=None, help="comma-separated numba thread counts "
              "[default: all cores]")
@click.option("--steps", default=40, show_default=True, type=click.IntRange(1),
              help="timed steps per size")
@click.option("--warmup", default=5, show_default=True, type=click.IntRange(1),
              help="untimed steps first (compilation, first AMG hierarchy)")
@click.option("--repeat", default=1, show_default=True, type=click.IntRange(1),
              help="rounds of runs, each run in a fresh process and every size and "
              "thread count once a round; the fastest is reported, with the median and, "
              "for several thread counts, the speed-up of paired runs")
@click.option("--case", "case_name", default="dam-break", show_default=True,
              help="built-in case")
@click.option("--source", default=None, help="a PPE source term, run in the paper's scheme "
              "(its operators and dt cap, as its Table 1); default: the default scheme")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="configuration override, e.g. solver.preconditioner=jacobi")
@click.option("--checkpoint", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              default=None, help="continue this checkpoint (a flowing state) instead of "
              "starting the case from rest; --sizes, --case, --source and --set are not used")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None,
              help="also write the results as JSON")
def bench(sizes: str, threads: str | None, steps: int, warmup: int, repeat: int, case_name: str,
          source: str | None, settings: tuple[str, ...], json_path: Path | None,
          checkpoint: Path | None) -> None:
    """Time the full step on this machine: particle-steps/s, phases, PPE iterations, memory.

    With --checkpoint the steps continue a saved run (e.g. the checkpoint.npz of a
    dam break stopped in its flowing phase) instead of starting from rest.
    """
    import json
    import os

    from . import bench as _bench
    from .io import atomic_write_text

    try:
        size_list = [int(v) for v in sizes.split(",")]
        thread_list = ([int(v) for v in threads.split(",")] if threads
                       else [os.cpu_count() or 1])
    except ValueError:
        _fail(f"--sizes/--threads: comma-separated integers expected, got {sizes!r}/{threads!r}")
    if case_name not in CASES:
        _fail(f"unknown case {case_name!r}; allowed: {', '.join(CASES)}")
    if source is not None and source not in SOURCE_TERMS:
        _fail(SOURCE_TERMS.unknown(source))
    try:
        overrides = {".".join(path): value for path, value in map(parse_override, settings)}
        case_config(case_name, overrides)
    except ConfigError as exc:
        _fail(exc.cli)
    if checkpoint is not None:
        from . import checkpoint as _checkpoint
        from .io import read_checkpoint

        try:
            stored = _checkpoint.checkpoint_config(read_checkpoint(checkpoint))
        except (OSError, ValueError, KeyError) as exc:
            _fail(f"--checkpoint {str(checkpoint)!r}: not a readable checkpoint ({exc})")
        case_name = stored.get("name", case_name)
        scheme = f"the checkpoint's scheme ({stored['numerics']['source']})"
        size_list = [0]  # the checkpoint's own particles
    else:
        scheme = ("the default scheme" if source is None else f"the paper's scheme, {source}")
    console.print(f"mpsflow {__version__} bench: {case_name}, {scheme}; {_bench.machine()}")
    total = repeat * len(size_list) * len(thread_list)
    with console.status(f"run 1 of {total}") as status:
        done = 0

        def report(r: dict) -> None:
            nonlocal done
            done += 1
            console.print(f"{r['particles']:>9} particles  {r['threads']} thread(s)  "
                          f"{r['ms_per_step']:8.2f} ms/step  "
                          f"{r['particle_steps_per_second']:>11,.0f} particle-steps/s  "
                          f"PPE {r['ppe_iterations_mean']:.1f} it  {r['peak_rss_mb']:.0f} MB "
                          f"({r['bytes_per_particle']:,.0f} bytes/particle)")
            status.update(f"run {min(done + 1, total)} of {total}")

        rows = _bench.bench_rounds(
            size_list, thread_list, repeat, on_run=report, steps=steps, warmup=warmup,
            case=case_name, source=source, overrides=overrides,
            checkpoint=None if checkpoint is None else str(checkpoint))
    click.echo(_bench.markdown_table(rows))
    for line in _bench.speedup_lines(rows):
        click.echo(line)
    if checkpoint is None:
        console.print("timed from the initial state, the cheapest steps of a run (a dam break "
                      "at rest); --checkpoint FILE times a saved, flowing state")
    if json_path is not None:
        atomic_write_text(json_path, json.dumps({"machine": _bench.machine(), "rows": rows,
                                                 "speedups": _bench.thread_speedups(rows)},
                                                indent=1))


if __name__ == "__main__":  # pragma: no cover
    main()
