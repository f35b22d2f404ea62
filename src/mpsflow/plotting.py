"""Pictures of a results folder: probe series, particle snapshots, an animation, a summary.

Reads only files (through :mod:`mpsflow.io`) and draws on matplotlib figures with
the headless Agg canvas (no display needed, and pyplot's global backend is left
alone, so a notebook keeps its own); no physics module imports this one.

* :func:`plot_probes`: one PNG per probe field (``pressure`` by default) with every
  probe's kernel-averaged series against time.
* :func:`plot_snapshots`: one PNG per chosen time, fluid particles coloured by a
  field on a colour scale fixed across the snapshots, wall and dummy particles grey.
* :func:`animate`: a GIF of the frames (matplotlib's PillowWriter).
* :func:`run_info`: the run summary as text lines (for a run without a summary, one
  killed say, what its checkpoint holds).

A damaged results folder (a file that is not what the run writes, a frame missing)
raises ValueError or FileNotFoundError with one line naming the file.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from . import io
from .particles import FLUID

__all__ = ["FIELD_UNITS", "animate", "frame_list", "plot_probes", "plot_snapshots", "run_info",
           "select_frames"]

#: Units of the fields that frames and probes carry (for axis and colour-bar labels).
FIELD_UNITS: dict[str, str] = {
    "pressure": "Pa", "source": "Pa/m^2", "divergence": "1/s", "pnd": "-", "density": "kg/m^3",
    "speed": "m/s", "surface": "-", "kind": "-", "id": "-",
}
#: Default number of snapshots when no times are given.
DEFAULT_SNAPSHOTS: int = 4
GREY = "0.65"


def _figure(figsize: tuple[float, float], dpi: int) -> tuple[Figure, Any]:
    """A figure on an Agg canvas (headless) with one axes."""
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _label(field: str) -> str:
    return f"{field} ({FIELD_UNITS.get(field, '-')})"


def frame_list(run_dir: str | Path) -> list[tuple[float, Path]]:
    """The ``(time, file)`` pairs of the run's PVD series."""
    pvd = Path(run_dir) / "run.pvd"
    if not pvd.exists():
        raise FileNotFoundError(f"{pvd}: no frames (is {run_dir} a results folder?)")
    return io.read_pvd(pvd)


def select_frames(frames: Sequence[tuple[float, Path]], times: Sequence[float] | None = None,
                  count: int = DEFAULT_SNAPSHOTS) -> list[tuple[float, Path]]:
    """The frames nearest to ``times`` (duplicates dropped), or ``count`` frames spread
    evenly from the first to the last."""
    if not frames:
        return []
    if times:
        stamps = np.array([t for t, _ in frames])
        picked = sorted({int(np.argmin(np.abs(stamps - t))) for t in times})
    else:
        picked = sorted({int(round(k)) for k in np.linspace(0, len(frames) - 1,
                                                            min(count, len(frames)))})
    return [frames[k] for k in picked]


def _field_values(frame: dict[str, np.ndarray], field: str) -> np.ndarray:
    if field == "speed":
        return np.linalg.norm(frame["velocity"], axis=1)
    if field not in frame:
        names = sorted(k for k, v in frame.items() if v.ndim == 1 and k != "TimeValue")
        raise ValueError(f"frames have no field {field!r}; available: speed, {', '.join(names)}")
    values = np.asarray(frame[field], dtype=float)
    return values if values.ndim == 1 else np.linalg.norm(values, axis=1)


def _load_frames(selected: Sequence[tuple[float, Path]], field: str
                 ) -> list[tuple[float, dict[str, np.ndarray], np.ndarray]]:
    """The frames ``selected`` with the values of ``field``, checked: points (N, 3), and a
    kind and the field's values for each of them."""
    loaded = []
    for t, path in selected:
        frame = io.read_frame(path)
        points = frame.get("points", np.zeros((0, 0)))
        n = points.shape[0]
        if points.ndim != 2 or points.shape[1] != 3 or "kind" not in frame or (
                field == "speed" and "velocity" not in frame):
            raise ValueError(f"{path}: not a frame of mpsflow (points, kind"
                             + (", velocity" if field == "speed" else "") + ")")
        values = _field_values(frame, field)
        if frame["kind"].shape != (n,) or values.shape != (n,):
            raise ValueError(f"{path}: kind or {field} does not hold one value per particle")
        loaded.append((t, frame, values))
    return loaded


def _colour_range(loaded: Sequence[tuple[float, dict[str, np.ndarray], np.ndarray]]
                  ) -> tuple[float, float]:
    """(vmin, vmax) of the field over the fluid particles of every loaded frame."""
    values = [v[f["kind"] == FLUID] for _, f, v in loaded]
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.zeros(0)
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def _extent(loaded: Sequence[tuple[float, dict[str, np.ndarray], np.ndarray]]
            ) -> tuple[np.ndarray, np.ndarray]:
    points = np.concatenate([f["points"] for _, f, _ in loaded])
    return points.min(axis=0), points.max(axis=0)


def _snapshot_size(extent: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
    """Figure size (inches) 8 wide with a height that fits the particles' aspect ratio."""
    span = np.maximum(extent[1] - extent[0], 1e-12)
    ratio = float(span[-1] / span[0]) if span.size > 1 else 0.5
    return 8.0, float(np.clip(6.4 * ratio + 1.4, 2.5, 9.0))


def _spacing(run_dir: Path) -> float | None:
    try:
        return float(json.loads((run_dir / "summary.json").read_text())["spacing"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _draw(ax: Any, fig: Figure, frame: dict[str, np.ndarray], values: np.ndarray,
          vrange: tuple[float, float], extent: tuple[np.ndarray, np.ndarray],
          spacing: float | None, cmap: str) -> Any:
    """Scatter one frame into ``ax``: fluid coloured, walls grey; returns the fluid artist."""
    lo, hi = extent
    axis_y = 1 if frame["points"].shape[1] < 3 or np.ptp(frame["points"][:, 2]) == 0 else 2
    xy = frame["points"][:, [0, axis_y]]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[axis_y], hi[axis_y])
    ax.set_aspect("equal")
    size = 4.0
    if spacing is not None:
        fig.canvas.draw()
        width_pt = ax.get_window_extent().width * 72.0 / fig.dpi
        span = max(hi[0] - lo[0], 1e-12)
        size = max((spacing * width_pt / span) ** 2, 0.2)
    fluid = frame["kind"] == FLUID
    ax.scatter(xy[~fluid, 0], xy[~fluid, 1], s=size, c=GREY, marker="s", linewidths=0)
    artist = ax.scatter(xy[fluid, 0], xy[fluid, 1], s=size, c=values[fluid], cmap=cmap,
                        vmin=vrange[0], vmax=vrange[1], linewidths=0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel(("y" if axis_y == 1 else "z") + " (m)")
    return artist


def plot_snapshots(run_dir: str | Path, field: str = "pressure",
                   times: Sequence[float] | None = None, out_dir: str | Path | None = None,
                   cmap: str = "viridis", dpi: int = 120) -> list[Path]:
    """Write one PNG per snapshot (frames nearest ``times``, default 4 spread over the run).

    Fluid particles are coloured by ``field`` (a frame field, or ``speed``) on one colour
    scale for all snapshots; wall and dummy particles are grey. Files go to
    ``out_dir`` (default ``run_dir/plots``) as ``snapshot_<field>_<k>.png``.
    """
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    loaded = _load_frames(select_frames(frame_list(run_dir), times), field)
    if not loaded:
        raise ValueError(f"{run_dir / 'run.pvd'}: lists no frames")
    vrange = _colour_range(loaded)
    extent = _extent(loaded)
    spacing = _spacing(run_dir)
    written = []
    for k, (t, frame, values) in enumerate(loaded):
        fig, ax = _figure(_snapshot_size(extent), dpi)
        artist = _draw(ax, fig, frame, values, vrange, extent, spacing, cmap)
        fig.colorbar(artist, ax=ax, label=_label(field), fraction=0.046, pad=0.03)
        ax.set_title(f"{run_dir.name}: {field} at t = {t:.4g} s")
        fig.tight_layout()
        path = out / f"snapshot_{field}_{k:02d}.png"
        with io.atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
        written.append(path)
    return written


def plot_probes(run_dir: str | Path, fields: Sequence[str] = ("pressure",),
                out_dir: str | Path | None = None, dpi: int = 120) -> list[Path]:
    """Write one PNG per probe field: every probe's kernel-averaged series against time.

    Files go to ``out_dir`` (default ``run_dir/plots``) as ``probes_<field>.png``.
    Raises FileNotFoundError when the run has no probes.csv.
    """
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    path = run_dir / "probes.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path}: the run recorded no probes")
    table = io.read_csv(path)
    numeric = [c for c, v in table.items() if v.dtype.kind in "iuf"]
    if "time" not in numeric:
        raise ValueError(f"{path}: no numeric time column (not a probe table of mpsflow)")
    written = []
    for field in fields:
        columns = [c for c in numeric if c.endswith(f".{field}")]
        if not columns:
            raise ValueError(f"probes.csv has no field {field!r}; available: "
                             + ", ".join(sorted({c.split('.', 1)[1] for c in table if '.' in c})))
        fig, ax = _figure((7, 4), dpi)
        for c in columns:
            ax.plot(table["time"], table[c], label=c.split(".")[0], lw=1.0)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(_label(field))
        ax.set_title(f"{run_dir.name}: probe {field}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        target = out / f"probes_{field}.png"
        with io.atomic_path(target) as tmp:
            fig.savefig(tmp, format="png")
        written.append(target)
    return written


def animate(run_dir: str | Path, field: str = "pressure", out: str | Path | None = None,
            fps: int = 10, max_frames: int = 200, cmap: str = "viridis", dpi: int = 80) -> Path:
    """Write a GIF of the run's frames coloured by ``field`` (default ``run_dir/run_<field>.gif``).

    At most ``max_frames`` frames, evenly spread, on one colour scale.
    """
    from matplotlib.animation import PillowWriter

    run_dir = Path(run_dir)
    target = Path(out) if out is not None else run_dir / f"run_{field}.gif"
    loaded = _load_frames(select_frames(frame_list(run_dir), count=max_frames), field)
    if not loaded:
        raise FileNotFoundError(f"{run_dir}: no frames to animate")
    vrange = _colour_range(loaded)
    extent = _extent(loaded)
    spacing = _spacing(run_dir)
    fig, ax = _figure(_snapshot_size(extent), dpi)
    writer = PillowWriter(fps=fps)
    with io.atomic_path(target) as tmp:
        # PillowWriter picks the format from the suffix; the temporary name has none
        gif = tmp.with_name(tmp.name + ".gif")
        try:
            with writer.saving(fig, str(gif), dpi):
                for k, (t, frame, values) in enumerate(loaded):
                    ax.clear()
                    artist = _draw(ax, fig, frame, values, vrange, extent, spacing, cmap)
                    if k == 0:
                        fig.colorbar(artist, ax=ax, label=_label(field), fraction=0.046, pad=0.03)
                    ax.set_title(f"{run_dir.name}: {field} at t = {t:.4g} s")
                    writer.grab_frame()
            gif.replace(tmp)
        finally:
            gif.unlink(missing_ok=True)
    return target


def run_info(run_dir: str | Path) -> list[str]:
    """The run summary of ``run_dir`` as text lines (configuration, counts, speed, health)."""
    run_dir = Path(run_dir)
    path = run_dir / "summary.json"
    if not path.exists():
        if (run_dir / "checkpoint.npz").exists():
            return _unfinished_info(run_dir)
        raise FileNotFoundError(f"{path}: no summary (is {run_dir} a results folder?)")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(summary, dict):
            raise TypeError(f"a JSON {type(summary).__name__}, not an object")
        return _summary_lines(run_dir, summary)
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ValueError(f"{path}: not a run summary of mpsflow ({type(exc).__name__}: "
                         f"{exc})") from None


def _unfinished_info(run_dir: Path) -> list[str]:
    """The lines of :func:`run_info` for a run that wrote no summary (killed, or still
    running): what its checkpoint says."""
    path = run_dir / "checkpoint.npz"
    data = io.read_checkpoint(path)
    try:
        config = json.loads(str(data["config"]))
        # format 3 names the clock's entries clock.*; formats 1 and 2 do not
        step = int(data["clock.step"] if "clock.step" in data else data["step"])
        time = float(data["clock.time"] if "clock.time" in data else data["time"])
        numerics = config.get("numerics", {})
        lines = [
            f"run:        {run_dir}",
            "status:     unfinished (no summary.json: the run was killed or is still running)",
            f"case:       {config.get('name')} (source {numerics.get('source')}, dimension "
            f"{config.get('dimension')})",
            f"spacing:    {config.get('particles', {}).get('spacing')} m",
            f"checkpoint: step {step}, t = {time:.6g} s",
        ]
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ValueError(f"{path}: not a checkpoint of mpsflow ({type(exc).__name__}: "
                         f"{exc})") from None
    return [*lines, f"resume:     mpsflow run --resume {run_dir}"]


def _summary_lines(run_dir: Path, s: dict[str, Any]) -> list[str]:
    """The lines of :func:`run_info` for the summary ``s``."""
    counts = s.get("particles_initial", {})
    lines = [
        f"run:        {run_dir}",
        f"status:     {s.get('status', 'completed')}"
        + (f" ({s['stop_reason']})" if s.get("stop_reason") else ""),
        f"case:       {s.get('case')} (source {s.get('source')}, dimension {s.get('dimension')})",
        f"spacing:    {s.get('spacing')} m",
        "particles:  " + ", ".join(f"{k} {v}" for k, v in counts.items())
        + f"; lost {s.get('particles_lost', 0)}",
        f"steps:      {s.get('steps')} to t = {s.get('simulated_time', 0.0):.6g} s",
        f"wall time:  {s.get('wall_time', 0.0):.3f} s, "
        f"{s.get('particle_steps_per_second', 0.0):,.0f} particle-steps/s",
        f"PPE:        mean {s.get('ppe_iterations_mean', 0.0):.1f} / max "
        f"{s.get('ppe_iterations_max')} iterations, {s.get('ppe_unconverged_steps', 0)} "
        "unconverged steps",
        f"frames:     {s.get('frames')}",
    ]
    walls = s.get("particles_through_walls")
    if walls is not None:
        lines.append(f"walls:      {walls['now']} fluid particles beyond the first wall layer "
                     f"now, {walls['ever']} during the run")
    events = s.get("health_events", [])
    lines.append(f"health:     {len(events)} events" + (":" if events else ""))
    lines += [f"  [{'fatal' if e.get('fatal') else 'warning'}] {e['kind']}: {e['message']}"
              for e in events]
    if s.get("resume"):
        lines.append(f"resume:     {s['resume']}")
    return lines
