"""Command-line interface: a thin layer over :mod:`mpsflow.cases` and :class:`Simulation`.

Every user error (configuration, unknown case, unwritable folder) ends with
one line ``error: ...`` on stderr and exit status 2; a run that cannot
continue (non-finite values) ends with exit status 3.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import click
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from . import __version__
from .cases import CASES, case_config
from .config import ConfigError, apply_overrides, load_toml, to_dict, validate_config
from .integrator import PHASES
from .output import RUN_MARKERS
from .pressure.sources import SOURCE_TERMS
from .simulation import RunResult, Simulation, SimulationError

console = Console(stderr=True)


def _fail(message: str, status: int = 2) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(status)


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


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mpsflow")
def main() -> None:
    """mpsflow: MPS simulation of incompressible free-surface flow."""


@main.command()
@click.argument("case")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="override any option, e.g. --set numerics.source=ddaf (repeatable)")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="results folder (default: results/<case>-<source>, numbered if taken)")
@click.option("--overwrite", is_flag=True, help="allow writing into a folder holding a run")
@click.option("--quiet", "-q", is_flag=True, help="no progress bar or summary")
def run(case: str, settings: tuple[str, ...], out_dir: Path | None, overwrite: bool,
        quiet: bool) -> None:
    """Run CASE: a built-in case name (see `mpsflow cases`) or a TOML case file."""
    try:
        config = _load(case, settings)
        sim = Simulation(config)
        out = out_dir if out_dir is not None else _default_out(config.name, config.numerics.source)
        callbacks = [] if quiet else [ProgressDisplay(sim.config.time.end_time)]
        if not quiet:
            console.print(f"{config.name}: {sim.state.n} particles "
                          f"({sim.initial_counts['fluid']} fluid), l0 = {sim.spacing:g} m, "
                          f"source {config.numerics.source}, output {out}")
        result = sim.run(out_dir=out, callbacks=callbacks, overwrite=overwrite)
    except ConfigError as exc:
        _fail(str(exc))
    except SimulationError as exc:
        _fail(str(exc), status=3)
    except OSError as exc:
        _fail(f"{exc.filename or ''}: {exc.strerror or exc}")
    except KeyboardInterrupt:
        _fail("interrupted", status=130)
    if not quiet:
        _print_summary(result)


@main.command()
def cases() -> None:
    """List the built-in cases and the PPE source terms."""
    for name, info in CASES.items():
        click.echo(f"{name:14s} {info.description}")
    click.echo("\nsource terms (numerics.source):")
    for name, term in sorted(SOURCE_TERMS.items()):
        click.echo(f"  {name:8s} {term.description} [{term.reference}]")


@main.command("show-config")
@click.argument("case")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE", help="override an option")
def show_config(case: str, settings: tuple[str, ...]) -> None:
    """Print the full configuration of CASE as TOML (every option with its value)."""
    import tomli_w

    try:
        config = _load(case, settings)
    except ConfigError as exc:
        _fail(str(exc))
    click.echo(tomli_w.dumps(to_dict(config)), nl=False)


if __name__ == "__main__":  # pragma: no cover
    main()
