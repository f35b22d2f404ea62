"""Checkpoints: everything a :class:`~mpsflow.simulation.Simulation` needs to continue a run.

A checkpoint is a flat mapping of names to numpy arrays (saved as one NPZ file by
:func:`mpsflow.io.write_checkpoint`):

===================== =================================================================
key                    content
===================== =================================================================
``format``             :data:`FORMAT`
``config``             the resolved configuration (JSON text)
``state.<field>``      every :class:`~mpsflow.particles.ParticleState` array (position,
                       velocity, kind, pressure (the PPE warm start), ids, pnd, density,
                       divergence, source, surface)
``time``, ``step``     simulated time (s) and step count
``lost``               fluid particles removed so far
``next_probe``         the next probe time (s)
``probe_rows``         the probe series recorded so far (rows x columns)
``nlist.reference``    positions the neighbour list was last built from
``solver.*``           the PPE solver's AMG hierarchy (its arrays, :class:`~mpsflow.pressure.
                       amg.Hierarchy`) and its age (absent for the other preconditioners;
                       checkpoints of earlier versions hold the matrix it was built from)
``run``                run statistics, phase times, initial counts, health monitor state
                       (JSON text)
``writer.*``           the results writer's own schedule (frames, step table)
===================== =================================================================

The neighbour list is rebuilt from ``nlist.reference`` on restore, so a resumed run
meets exactly the pair lists of an uninterrupted one, and the AMG hierarchy is the
stored one: the run continues bit for bit.

This module only builds and reads mappings; it writes no files.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .config import to_dict
from .neighbors import NeighborList
from .particles import ParticleState

if TYPE_CHECKING:
    from .simulation import Simulation

#: Format tag stored in every checkpoint. Format 2 stores the PPE solver's AMG hierarchy
#: under ``solver.*``; an mpsflow that reads only format 1 stops on the tag with a one-line
#: error instead of failing on the missing matrix.
FORMAT: str = "mpsflow-checkpoint-2"
#: The formats this version reads: its own, and format 1, whose ``solver.*`` entries are
#: the matrix the hierarchy was built from (the hierarchy is rebuilt from it).
READABLE_FORMATS: tuple[str, ...] = (FORMAT, "mpsflow-checkpoint-1")
#: The prefix of every format tag.
_FORMAT_PREFIX: str = "mpsflow-checkpoint-"
#: File name of the checkpoint in a results folder.
CHECKPOINT_NAME: str = "checkpoint.npz"


@dataclass
class Snapshot:
    """A simulation between two steps (the "last good state"), recorded without copying.

    It holds the state's arrays themselves: a step never writes into the arrays of the
    state it starts from (:func:`~mpsflow.integrator.advance` puts new ones in their
    place; sorting and removing particles make new ones too), so they stay the state
    before the step (tested). Copying them took 0.2 ms of a 20k-particle step (cold
    caches) and held 78 MB more at a million particles.
    """

    arrays: dict[str, np.ndarray]
    time: float
    step: int
    lost: int
    next_probe: float | None
    probe_rows: int
    run: dict[str, Any]
    reference: np.ndarray
    builds: int
    solver: dict[str, np.ndarray]

    @classmethod
    def capture(cls, sim: Simulation) -> Snapshot:
        """Record the state of ``sim`` now (arrays held, not copied; probe rows counted)."""
        return cls(
            arrays=sim.state.arrays(),
            time=sim.time, step=sim.step_count, lost=sim.lost, next_probe=sim.next_probe,
            probe_rows=len(sim.probes), run=sim.run_state(), reference=sim.nlist.reference,
            builds=sim.nlist.builds, solver=sim.solver.state())


def to_arrays(sim: Simulation, snap: Snapshot) -> dict[str, np.ndarray]:
    """The checkpoint mapping of snapshot ``snap`` of ``sim``."""
    rows = sim.probes.columns()
    table = np.column_stack([rows[c].astype(float) for c in sim.probes.column_names])
    data: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "config": np.array(json.dumps(to_dict(sim.config))),
        "time": np.array(snap.time),
        "step": np.array(snap.step),
        "lost": np.array(snap.lost),
        "next_probe": np.array(np.nan if snap.next_probe is None else snap.next_probe),
        "probe_rows": table[: snap.probe_rows],
        "nlist.reference": snap.reference,
        "nlist.builds": np.array(snap.builds),
        "run": np.array(json.dumps(snap.run)),
    }
    for name, value in snap.solver.items():
        data[f"solver.{name}"] = value
    for name, value in snap.arrays.items():
        data[f"state.{name}"] = value
    return data


def checkpoint_config(data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The configuration stored in a checkpoint mapping (plain data)."""
    check_format(data)
    return json.loads(str(data["config"]))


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


def restore(sim: Simulation, data: Mapping[str, np.ndarray]) -> None:
    """Put the state stored in ``data`` into ``sim`` (built from the same configuration)."""
    check_format(data)
    sim.state = ParticleState(**{k.split(".", 1)[1]: np.asarray(v) for k, v in data.items()
                                 if k.startswith("state.")})
    sim.time = float(data["time"])
    sim.step_count = int(data["step"])
    sim.lost = int(data["lost"])
    next_probe = float(data["next_probe"])
    sim.next_probe = None if np.isnan(next_probe) else next_probe
    rows = np.asarray(data["probe_rows"], dtype=float)
    sim.probes.load({c: rows[:, k] for k, c in enumerate(sim.probes.column_names)})
    sim.load_run_state(json.loads(str(data["run"])))
    nl = sim.nlist
    sim.nlist = NeighborList.build(np.asarray(data["nlist.reference"], dtype=np.float64),
                                   nl.radius, nl.skin, nl.bounds, nl.sub_radii)
    sim.nlist.builds = int(data["nlist.builds"])
    sim.solver.load_state({k.split(".", 1)[1]: np.asarray(v) for k, v in data.items()
                           if k.startswith("solver.")})
