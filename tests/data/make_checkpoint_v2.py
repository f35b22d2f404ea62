"""Make the format-2 checkpoint fixture with mpsflow at commit 6b114a7 (the last version
that writes format 2), and what that version gets when it continues the run:

    git worktree add /tmp/base 6b114a7
    NUMBA_NUM_THREADS=1 PYTHONPATH=/tmp/base/src python tests/data/make_checkpoint_v2.py

``checkpoint_v2.npz``: a hydrostatic tank at l0 = 0.03 m (AMG preconditioner, so the
solver's hierarchy is stored) after 34 steps, written by the results writer;
``checkpoint_v2_continued.npz``: the particles and probe series after continuing it
from the checkpoint to ``CONTINUE_TO`` (past step 100: a sort and a new hierarchy).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

import mpsflow.cases as cases
from mpsflow.simulation import Simulation

RUN = {"spacing": 0.03, "end_time": 0.01, "output__frame_interval": 0.005,
       "output__checkpoint_interval": 0.0, "output__probe_interval": 0.001,
       "solver__preconditioner": "amg"}
CONTINUE_TO = 0.04
DATA = Path(__file__).parent


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cases.hydrostatic(**RUN).run(out_dir=out)
        shutil.copy(out / "checkpoint.npz", DATA / "checkpoint_v2.npz")
    sim = Simulation.from_checkpoint(DATA / "checkpoint_v2.npz",
                                     [f"time.end_time={CONTINUE_TO}"])
    result = sim.run()
    np.savez_compressed(DATA / "checkpoint_v2_continued.npz", steps=sim.step_count,
                        **sim.state.arrays(),
                        **{f"probes.{k}": v for k, v in result.probes.items()})


if __name__ == "__main__":
    main()
