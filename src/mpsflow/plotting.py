"""Pictures of a results folder: probe series, particle snapshots, an animation, a summary.

Reads only files (through :mod:`mpsflow.io`) and draws on matplotlib figures with
the headless Agg canvas (no display needed, and pyplot's global backend is left
alone, so a notebook keeps its own); no physics module imports this one.

* :func:`plot_probes`: one PNG per probe field (``pressure`` by default) with every
  probe's kernel-averaged series against time.
* :func:`plot_snapshots`: one PNG per chosen time, fluid particles coloured by a
  field on a colour scale fixed across the snapshots, wall and dummy particles grey; for a
  3D run (z vertical) two per time: an oblique view (solids faint) and the vertical slice
  of the particles within l0/2 of a plane y = const (:func:`slice_mask`), drawn in x-z.
* :func:`animate`: a GIF of the frames (matplotlib's PillowWriter); of the slice in 3D.
* :func:`run_info`: the run summary as text lines (for a run without a summary, one
  killed say, what its checkpoint holds).

A damaged results folder (a file that is not what the run writes, a frame missing)
raises ValueError or FileNotFoundError with one line naming the file.
"""

from __future__ import annotations

import itertools
import json
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from . import io
from .particles import FLUID

__all__ = ["FIELD_UNITS", "animate", "frame_list", "plot_probes", "plot_snapshots", "run_info",
           "select_frames", "slice_mask"]

#: Units of the fields that frames and probes carry (for axis and colour-bar labels).
FIELD_UNITS: dict[str, str] = {
    "pressure": "Pa", "source": "Pa/m^2", "divergence": "1/s", "pnd": "-", "density": "kg/m^3",
    "speed": "m/s", "surface": "-", "kind": "-", "id": "-",
}
#: Default number of snapshots when no times are given.
DEFAULT_SNAPSHOTS: int = 4
GREY = "0.65"
#: Elevation and azimuth (degrees) of the oblique view of a 3D run: from the front left.
VIEW_ANGLES: tuple[float, float] = (22.0, -60.0)
#: Opacity of the solid particles in the oblique view (they must not hide the fluid).
SOLID_ALPHA: float = 0.08


def _figure(figsize: tuple[float, float], dpi: int, projection: str | None = None
            ) -> tuple[Figure, Any]:
    """A figure on an Agg canvas (headless) with one axes (``projection="3d"``: mplot3d's)."""
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(projection=projection)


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


def _config(run_dir: Path) -> dict[str, Any]:
    """The run's config.toml as a mapping ({} when it is missing or not TOML)."""
    try:
        return tomllib.loads((run_dir / "config.toml").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _spacing(run_dir: Path, from_config: bool = False) -> float | None:
    """The particle spacing l0 (m) from summary.json, else (``from_config``) from
    config.toml; None if neither holds it."""
    try:
        return float(json.loads((run_dir / "summary.json").read_text())["spacing"])
    except (OSError, KeyError, ValueError, TypeError):
        if not from_config:
            return None
    try:
        return float(_config(run_dir)["particles"]["spacing"])
    except (KeyError, ValueError, TypeError):
        return None


def _obstacle_boxes(run_dir: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (lower, upper) corners of the 3D obstacles that the run's config.toml names."""
    try:
        boxes = [(np.asarray(o["lower"], float), np.asarray(o["upper"], float))
                 for o in _config(run_dir).get("obstacles", [])]
    except (KeyError, ValueError, TypeError):
        return []
    return [(lo, hi) for lo, hi in boxes if lo.shape == hi.shape == (3,)]


def _is_3d(extent: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether the particles span a third axis (frames pad 2D runs with z = 0)."""
    return bool(extent[1][2] > extent[0][2])


def slice_mask(points: np.ndarray, y: float, spacing: float) -> np.ndarray:
    """Which particles lie in the vertical slice at ``y``: |y_i - y| < l0/2 (``spacing`` l0)."""
    return np.abs(points[:, 1] - y) < 0.5 * spacing


def _slice_plane(loaded: Sequence[tuple[float, dict[str, np.ndarray], np.ndarray]],
                 extent: tuple[np.ndarray, np.ndarray], slice_y: float | None) -> float:
    """The y (m) of a 3D run's slice: ``slice_y``, by default the particle row nearest the
    middle of the particles' y-extent (the middle itself can fall between two rows)."""
    lo, hi = float(extent[0][1]), float(extent[1][1])
    if slice_y is None:
        y = loaded[0][1]["points"][:, 1]
        return float(y[np.argmin(np.abs(y - 0.5 * (lo + hi)))])
    if not lo <= slice_y <= hi:
        raise ValueError(f"slice y = {slice_y:g} m: outside the particles (y from {lo:.4g} "
                         f"to {hi:.4g} m)")
    return float(slice_y)


def _scene(run_dir: Path, loaded: Sequence[tuple[float, dict[str, np.ndarray], np.ndarray]],
           slice_y: float | None
           ) -> tuple[tuple[float, float], tuple[np.ndarray, np.ndarray], float | None,
                      tuple[float, float] | None]:
    """What every picture of ``loaded`` shares: the colour range, the particles' extent,
    l0 (None if unknown) and, for a 3D run, the slice (its y and l0; None for a 2D run)."""
    vrange, extent = _colour_range(loaded), _extent(loaded)
    if not _is_3d(extent):
        if slice_y is not None:
            raise ValueError(f"{run_dir}: a 2D run has no slice (slice y is for 3D runs)")
        return vrange, extent, _spacing(run_dir), None
    spacing = _spacing(run_dir, from_config=True)
    if spacing is None:
        raise ValueError(f"{run_dir / 'summary.json'}: no particle spacing (nor in "
                         "config.toml); the 3D slice needs it")
    return vrange, extent, spacing, (_slice_plane(loaded, extent, slice_y), spacing)


def _in_slice(frame: dict[str, np.ndarray], values: np.ndarray,
              plane: tuple[float, float] | None) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The points, kinds and values of the particles in the slice ``plane`` (y, l0); all
    of them when ``plane`` is None (a 2D run)."""
    if plane is None:
        return frame, values
    keep = slice_mask(frame["points"], *plane)
    return {"points": frame["points"][keep], "kind": frame["kind"][keep]}, values[keep]


def _slice_title(plane: tuple[float, float]) -> str:
    """The title's note of the slice ``plane`` (y, l0)."""
    return f"slice y = {plane[0]:.4g} m"


def _draw(ax: Any, fig: Figure, frame: dict[str, np.ndarray], values: np.ndarray,
          vrange: tuple[float, float], extent: tuple[np.ndarray, np.ndarray],
          spacing: float | None, cmap: str) -> Any:
    """Scatter one frame into ``ax`` in x-y (x-z for a 3D run's slice): fluid coloured,
    walls grey; returns the fluid artist."""
    lo, hi = extent
    axis_y = 2 if _is_3d(extent) else 1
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


def _outline(ax: Any, lo: np.ndarray, hi: np.ndarray, color: str) -> None:
    """Draw the 12 edges of the box [lo, hi] into the 3D axes ``ax``."""
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    for a, b in itertools.combinations(corners, 2):
        if np.count_nonzero(a != b) == 1:
            ax.plot(*zip(a, b, strict=True), color=color, lw=0.8, zorder=1)


def _draw_view(ax: Any, fig: Figure, frame: dict[str, np.ndarray], values: np.ndarray,
               vrange: tuple[float, float], extent: tuple[np.ndarray, np.ndarray],
               spacing: float, cmap: str, obstacles: Sequence[tuple[np.ndarray, np.ndarray]]
               ) -> Any:
    """The oblique view of a 3D frame in the 3D axes ``ax`` (filling ``fig``): fluid
    coloured and drawn over everything else, the solids faint, the particles' bounding box
    and the ``obstacles`` outlined, equal aspect; returns the fluid artist."""
    lo, hi = extent
    fig.subplots_adjust(left=0.0, right=0.95, bottom=0.0, top=0.95)
    ax.computed_zorder = False  # the order drawn: solids, outlines, fluid
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]),
           xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect(tuple(hi - lo))
    ax.view_init(*VIEW_ANGLES)
    ax.grid(False)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((1.0, 1.0, 1.0, 0.0))
        axis.set_major_locator(MaxNLocator(4))
    fig.canvas.draw()
    width_pt = ax.get_window_extent().width * 72.0 / fig.dpi
    size = max((0.8 * spacing * width_pt / float(np.linalg.norm(hi - lo))) ** 2, 0.2)
    points, fluid = frame["points"], frame["kind"] == FLUID
    ax.scatter(*points[~fluid].T, s=size, c=GREY, alpha=SOLID_ALPHA, linewidths=0,
               depthshade=False)
    _outline(ax, lo, hi, "0.55")
    for box in obstacles:
        _outline(ax, *box, "0.15")
    artist = ax.scatter(*points[fluid].T, s=size, c=values[fluid], cmap=cmap, vmin=vrange[0],
                        vmax=vrange[1], linewidths=0, depthshade=False, zorder=3)
    return artist


def _save_png(fig: Figure, path: Path) -> Path:
    """Write ``fig`` to ``path`` as a PNG (atomically); returns ``path``."""
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_snapshots(run_dir: str | Path, field: str = "pressure",
                   times: Sequence[float] | None = None, out_dir: str | Path | None = None,
                   cmap: str = "viridis", dpi: int = 120, slice_y: float | None = None
                   ) -> list[Path]:
    """Write the PNGs of the snapshots (frames nearest ``times``, default 4 spread over the run).

    Fluid particles are coloured by ``field`` (a frame field, or ``speed``) on one colour
    scale for all snapshots; wall and dummy particles are grey. Files go to
    ``out_dir`` (default ``run_dir/plots``) as ``snapshot_<field>_<k>.png``. A 3D run gets
    two per snapshot: ``snapshot_<field>_<k>_view.png``, an oblique view with the solids
    faint, and ``snapshot_<field>_<k>_slice.png``, the particles within l0/2 of the plane
    y = ``slice_y`` in x-z (default: the particle row nearest the middle of the y-extent).
    """
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    loaded = _load_frames(select_frames(frame_list(run_dir), times), field)
    if not loaded:
        raise ValueError(f"{run_dir / 'run.pvd'}: lists no frames")
    vrange, extent, spacing, plane = _scene(run_dir, loaded, slice_y)
    obstacles = _obstacle_boxes(run_dir) if plane is not None else []
    written = []
    for k, (t, frame, values) in enumerate(loaded):
        name = f"snapshot_{field}_{k:02d}"
        title = f"{run_dir.name}: {field} at t = {t:.4g} s"
        if plane is not None:
            fig, ax = _figure((8.0, 5.0), dpi, projection="3d")
            artist = _draw_view(ax, fig, frame, values, vrange, extent, plane[1], cmap,
                                obstacles)
            fig.colorbar(artist, ax=ax, label=_label(field), shrink=0.6, pad=0.15)
            ax.set_title(title)
            written.append(_save_png(fig, out / f"{name}_view.png"))
            name, title = f"{name}_slice", f"{title}, {_slice_title(plane)}"
        fig, ax = _figure(_snapshot_size(extent), dpi)
        artist = _draw(ax, fig, *_in_slice(frame, values, plane), vrange, extent, spacing, cmap)
        fig.colorbar(artist, ax=ax, label=_label(field), fraction=0.046, pad=0.03)
        ax.set_title(title)
        fig.tight_layout()
        written.append(_save_png(fig, out / f"{name}.png"))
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
        written.append(_save_png(fig, out / f"probes_{field}.png"))
    return written


def animate(run_dir: str | Path, field: str = "pressure", out: str | Path | None = None,
            fps: int = 10, max_frames: int = 200, cmap: str = "viridis", dpi: int = 80,
            slice_y: float | None = None) -> Path:
    """Write a GIF of the run's frames coloured by ``field`` (default ``run_dir/run_<field>.gif``).

    At most ``max_frames`` frames, evenly spread, on one colour scale. A 3D run is animated
    in its vertical slice at ``slice_y`` (as in :func:`plot_snapshots`).
    """
    from matplotlib.animation import PillowWriter

    run_dir = Path(run_dir)
    target = Path(out) if out is not None else run_dir / f"run_{field}.gif"
    loaded = _load_frames(select_frames(frame_list(run_dir), count=max_frames), field)
    if not loaded:
        raise FileNotFoundError(f"{run_dir}: no frames to animate")
    vrange, extent, spacing, plane = _scene(run_dir, loaded, slice_y)
    fig, ax = _figure(_snapshot_size(extent), dpi)
    writer = PillowWriter(fps=fps)
    with io.atomic_path(target) as tmp:
        # PillowWriter picks the format from the suffix; the temporary name has none
        gif = tmp.with_name(tmp.name + ".gif")
        try:
            with writer.saving(fig, str(gif), dpi):
                for k, (t, frame, values) in enumerate(loaded):
                    ax.clear()
                    artist = _draw(ax, fig, *_in_slice(frame, values, plane), vrange, extent,
                                   spacing, cmap)
                    if k == 0:
                        fig.colorbar(artist, ax=ax, label=_label(field), fraction=0.046, pad=0.03)
                    ax.set_title(f"{run_dir.name}: {field} at t = {t:.4g} s"
                                 + (f", {_slice_title(plane)}" if plane else ""))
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
