"""Checkpoints: the states of a run's components, merged by name into one flat mapping.

A checkpoint maps names to numpy arrays (saved as one NPZ file by
:func:`mpsflow.io.write_checkpoint`): ``format`` (:data:`FORMAT`), ``config`` (the
resolved configuration, JSON text) and, for every component (a
:class:`~mpsflow.stateful.Stateful`) and every entry of its state,
``<component>.<entry>``. A simulation's components are

============ ==================================================================
component     entries
============ ==================================================================
``state``     the particles' arrays (position, velocity, kind, pressure (the PPE
              warm start), ids, pnd, density, divergence, source, surface)
``clock``     simulated time, step count, fluid particles lost, next probe time
``nlist``     the positions the neighbour list was last built from, its build count
``solver``    the PPE solver's AMG hierarchy and its age (none for the other
              preconditioners)
``probes``    the probe series recorded so far (rows x columns)
``health``    the health monitor's events and counters
``stats``     run statistics (steps, PPE iterations and residuals, dt range, wall time)
``phases``    the wall time per phase of the step
``writer``    the results writer's schedule (frames, step table), when it wrote one
============ ==================================================================

Restoring gives every component its own entries back (:func:`restore`); a component
checks what it takes (:func:`mpsflow.stateful.entry`), and an entry that does not fit
stops the restore with one line naming it. This module knows the components by name
only; it imports no other mpsflow module but :mod:`mpsflow.stateful` and writes no files.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .stateful import Entry, StateError, Stateful

#: Format tag stored in every checkpoint. Format 3 names every entry
#: ``<component>.<entry>``.
FORMAT: str = "mpsflow-checkpoint-3"
#: The formats this version reads: its own, and formats 2 and 1, whose entries
#: :func:`upgrade` renames (format 1 stores the matrix the AMG hierarchy was built from,
#: which the solver rebuilds it from).
READABLE_FORMATS: tuple[str, ...] = (FORMAT, "mpsflow-checkpoint-2", "mpsflow-checkpoint-1")
#: The prefix of every format tag.
_FORMAT_PREFIX: str = "mpsflow-checkpoint-"
#: File name of the checkpoint in a results folder.
CHECKPOINT_NAME: str = "checkpoint.npz"
#: Entries of formats 1 and 2 that format 3 keeps under another name.
_RENAMED: dict[str, str] = {"time": "clock.time", "step": "clock.step", "lost": "clock.lost",
                            "next_probe": "clock.next_probe", "probe_rows": "probes.rows"}


@dataclass(slots=True)
class Snapshot:
    """The states of a run's components between two steps, recorded without copying.

    ``states`` maps each component's name to its :meth:`~mpsflow.stateful.Stateful.state`;
    ``step`` and ``time`` say when it was taken. A component never writes into the
    arrays it handed out, so the snapshot stays the state it was taken from.
    """

    step: int
    time: float
    states: dict[str, Mapping[str, Entry]]

    @classmethod
    def capture(cls, components: Mapping[str, Stateful], step: int, time: float) -> Snapshot:
        """Record the state of every component now (arrays held, not copied)."""
        return cls(step, time, {name: c.state() for name, c in components.items()})


def to_arrays(snapshot: Snapshot, config: Mapping[str, Any],
              extra: Mapping[str, Mapping[str, Entry]] | None = None) -> dict[str, np.ndarray]:
    """The checkpoint mapping of ``snapshot``, of the resolved configuration ``config``
    (plain data) and of the states in ``extra`` (by component name)."""
    data: dict[str, np.ndarray] = {"format": np.array(FORMAT),
                                   "config": np.array(json.dumps(config))}
    for name, state in {**snapshot.states, **(extra or {})}.items():
        for key, value in state.items():
            data[f"{name}.{key}"] = np.asarray(value)
    return data


#: Configuration keys added after runs were first stored, with the value that reproduces
#: what a run did before the key existed (where it differs from today's default): the
#: walls of particles, the paper's operators (the default scheme changed in issue 24)
#: and the mixed source's fixed gamma.
_KEYS_BEFORE_THEY_EXISTED: dict[tuple[str, str], Any] = {
    ("numerics", "wall_boundary"): "particles",
    ("numerics", "laplacian"): "sph",
    ("numerics", "gradient"): "mps",
    ("numerics", "surface"): "pnd",
    ("numerics", "shifting"): "none",
    ("numerics", "mixed_relaxation_time"): 0.0,
}


def stored_config(config: dict[str, Any]) -> dict[str, Any]:
    """A resolved configuration as a run stored it (a checkpoint's, a run folder's
    ``config.toml``; plain data), completed in place: a key added since it was written
    takes the value that reproduces the run's behaviour (:data:`_KEYS_BEFORE_THEY_EXISTED`);
    other absent keys take their defaults when it is validated."""
    for (section, key), value in _KEYS_BEFORE_THEY_EXISTED.items():
        if isinstance(config.get(section), dict):
            config[section].setdefault(key, value)
    return config


def checkpoint_config(data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The configuration stored in a checkpoint mapping (plain data, :func:`stored_config`).
    Raises :class:`~mpsflow.stateful.StateError` for a ``config`` entry that is no JSON
    object."""
    check_format(data)
    try:
        config = json.loads(str(data["config"]))
    except ValueError as exc:
        raise StateError("config", f"unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(config, dict):
        raise StateError("config", f"a JSON {type(config).__name__}, not a configuration")
    return stored_config(config)


def check_format(data: Mapping[str, np.ndarray]) -> None:
    """Raise ValueError unless ``data`` is a checkpoint of a format this version reads
    (:data:`READABLE_FORMATS`); the message tells a newer format from something else."""
    tag = str(data["format"]) if "format" in data else None
    if tag in READABLE_FORMATS:
        return
    readable = ", ".join(repr(f) for f in READABLE_FORMATS)
    if tag is not None and tag.startswith(_FORMAT_PREFIX):
        raise ValueError(f"checkpoint format {tag!r} is not one this mpsflow reads "
                         f"({readable}); it was written by another mpsflow version")
    raise ValueError(f"not an mpsflow checkpoint (format {tag!r}, expected {readable})")


def upgrade(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The checkpoint mapping ``data`` of any readable format as one of :data:`FORMAT`.

    Formats 1 and 2 name the clock's and the probes' entries without a component
    (:data:`_RENAMED`) and keep run statistics, phase times and the health monitor's
    state in one JSON entry, ``run``; its initial particle counts follow from the
    configuration and are dropped. Raises ValueError for an unreadable format,
    :class:`~mpsflow.stateful.StateError` for a damaged ``run`` entry.
    """
    check_format(data)
    if str(data["format"]) == FORMAT:
        return dict(data)
    new = {_RENAMED.get(k, k): v for k, v in data.items() if k != "run"}
    new["format"] = np.array(FORMAT)
    try:
        run = json.loads(str(data["run"]))
        health = run["health"]
        new.update({f"stats.{k}": np.asarray(v) for k, v in run["stats"].items()})
        new.update({f"phases.{k}": np.asarray(v) for k, v in run["phase_seconds"].items()})
        new.update({"health.events": np.array(json.dumps(health["events"])),
                    "health.suppressed": np.array(json.dumps(health["suppressed"])),
                    "health.unconverged_streak": np.asarray(health["unconverged_streak"]),
                    "health.crossed_ids": np.asarray(health["crossed_ids"], dtype=np.int64),
                    "health.crossed_now": np.asarray(health["crossed_now"])})
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        if isinstance(exc, KeyError) and exc.args == ("run",):
            raise
        raise StateError("run", f"not the run state of a format-2 checkpoint "
                         f"({type(exc).__name__}: {exc})") from None
    return new


class Entries(Mapping[str, np.ndarray]):
    """One component's entries of a checkpoint mapping, by entry name; a missing entry
    raises KeyError with its full name ``<component>.<entry>``."""

    def __init__(self, component: str, data: Mapping[str, np.ndarray]) -> None:
        prefix = f"{component}."
        self.component = component
        self._entries = {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self._entries[key]
        except KeyError:
            raise KeyError(f"{self.component}.{key}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


def restore(components: Mapping[str, Stateful], data: Mapping[str, np.ndarray]) -> None:
    """Give every component its entries of the format-3 checkpoint mapping ``data``
    (:func:`upgrade`). Raises KeyError naming a missing entry and
    :class:`~mpsflow.stateful.StateError` naming one that does not fit."""
    for name, component in components.items():
        try:
            component.load_state(Entries(name, data))
        except StateError as exc:
            raise exc.within(name) from None
