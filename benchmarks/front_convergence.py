"""Martin & Moyce front under refinement: where the default and the paper's DDAF converge.

    python benchmarks/front_convergence.py --divisions 15 25 40 60 80

Runs the ``martin-moyce`` case (0.3 s) at L/l0 = each of ``--divisions`` in the default
scheme and in the paper's (DDAF, :data:`mpsflow.config.PAPER_SCHEME`) into ``--out``
(resumable: finished runs are kept, an interrupted one continues from its checkpoint),
then prints per run:

* the RMS relative front deviation from the experiment
  (:func:`mpsflow.studies.dam_break.front_deviation`, the figure of issue 24's target);
* the front speed dZ/dt* of a straight-line fit over 1.8 <= Z/L < 3.8 (past the
  column's collapse, before the far wall), for the simulation and for each measured
  series over the same range;
* t* at which the front passes Z/L = 2 and 3, simulated and measured (series means).

Speed and passage times separate a front that runs too fast from one that runs at the
measured speed from an earlier start; nothing is shifted or fitted to the data.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mpsflow.cases.martin_moyce import COLUMN_WIDTH
from mpsflow.config import PAPER_SCHEME
from mpsflow.studies import dam_break
from mpsflow.studies.runner import RunSpec, run_all

#: Z/L range of the speed fit.
SPEED_RANGE: tuple[float, float] = (1.8, 3.8)


def specs(divisions: list[int]) -> list[RunSpec]:
    """The default and the paper's DDAF at each L/l0, coarsest first."""
    out = []
    for n in sorted(divisions):
        base = {"particles.spacing": COLUMN_WIDTH / n, "time.end_time": 0.3}
        out += [RunSpec(f"default-L{n}", "martin-moyce", dict(base)),
                RunSpec(f"ddaf-L{n}", "martin-moyce", {**PAPER_SCHEME, **base})]
    return out


def speed(t_star: np.ndarray, z: np.ndarray) -> float:
    """dZ/dt* of the least-squares line through the points with Z/L in SPEED_RANGE."""
    keep = (z >= SPEED_RANGE[0]) & (z < SPEED_RANGE[1])
    return float(np.polyfit(t_star[keep], z[keep], 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("studies/front-convergence"))
    parser.add_argument("--divisions", type=int, nargs="+", default=[15, 25, 40, 60, 80])
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    runs = specs(args.divisions)
    run_all(runs, args.out, workers=args.workers)
    data = dam_break.experiment()
    series = [(data["t_star"][s], data["z_over_a"][s])
              for s in (data["series"] == name for name in np.unique(data["series"]))]
    measured = [speed(*s) for s in series]
    passes = [np.mean([np.interp(level, z, t) for t, z in series]) for level in (2.0, 3.0)]
    print(f"experiment: speed {', '.join(f'{v:.2f}' for v in measured)} (per series); "
          f"t* at Z/L = 2, 3: {passes[0]:.2f}, {passes[1]:.2f}")
    for spec in runs:
        t_star, z = dam_break.front_history(args.out / "runs" / spec.label)
        deviation, _ = dam_break.front_deviation(t_star, z)
        at = [float(np.interp(level, z, t_star)) for level in (2.0, 3.0)]
        print(f"{spec.label:12s} RMS deviation {100 * deviation:5.1f} %, speed "
              f"{speed(t_star, z):.2f}, t* at Z/L = 2, 3: {at[0]:.2f}, {at[1]:.2f}")


if __name__ == "__main__":
    main()
