"""Time-step noise (issue 24 item 6): the wall pressure of the dam break under each dt control.

    python benchmarks/dt_noise.py --spacing 0.005 --courant 0.05 --dt-factor 4

With the paper's cap (dt_max = 0.01 s/m x l0) the Courant limit C l0 / u_max never binds in
the built-in flows (it needs u_max > 20 m/s at C = 0.2), so dt is constant and no
time-step noise exists. The script makes the limit bind: dt_max is ``--dt-factor`` x
the paper's cap and C is ``--courant``. It then runs the ``dam-break`` case (the paper's
scheme) with each ``time.dt_control`` and with a fixed dt equal to the mean dt of the
``courant`` run, and prints per run:

* steps, mean dt, the fraction of steps whose dt differs from the previous one by more
  than 0.1 % and the RMS of the relative change dt_n / dt_{n-1} - 1;
* the noise index of p_A (:func:`mpsflow.studies.metrics.noise_index`) and its plateau
  mean over t sqrt(g/H) in ``dam_break.PLATEAU``, in rho g H.

The fixed-dt run shows what the noise of the flow itself is at that mean dt; the gap
between it and ``courant`` is the noise the changing dt adds.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import mpsflow.cases as cases
from mpsflow.cases.dam_break import COLUMN_HEIGHT
from mpsflow.config import PAPER_SCHEME
from mpsflow.studies import dam_break
from mpsflow.studies.metrics import noise_index


class DtRecorder:
    """A run service that keeps the dt of every step."""

    def __init__(self) -> None:
        self.dts: list[float] = []

    def start(self, sim: object) -> None: ...

    def after_step(self, sim: object, info: object) -> None:
        self.dts.append(info.dt)

    def finish(self, sim: object, result: object) -> None: ...

    def abort(self, sim: object, error: BaseException, result: object) -> None: ...


def measure(label: str, spacing: float, end_time: float, source: str,
            settings: dict) -> dict:
    """Run the dam break with ``settings``; dt and wall-pressure statistics (module doc)."""
    sim = cases.dam_break(spacing=spacing, end_time=end_time, output__probe_interval=0.001,
                          **{**PAPER_SCHEME, "numerics.source": source}, **settings)
    recorder = DtRecorder()
    result = sim.run(callbacks=[recorder])
    dt = np.asarray(recorder.dts)
    change = dt[1:] / dt[:-1] - 1.0
    t, p = result.probes["time"], result.probes["A.pressure"]
    scaled = t * np.sqrt(dam_break.GRAVITY / COLUMN_HEIGHT)
    plateau = (scaled >= dam_break.PLATEAU[0]) & (scaled <= dam_break.PLATEAU[1])
    rgh = dam_break.DENSITY * dam_break.GRAVITY * COLUMN_HEIGHT
    return {"run": label, "status": result.status, "steps": int(dt.size),
            "mean_dt": float(dt.mean()),
            "changed_steps": float(np.mean(np.abs(change) > 1e-3)),
            "rms_change": float(np.sqrt(np.mean(change**2))),
            "noise_index_A": noise_index(t, p),
            "plateau_rgh": float(np.mean(p[plateau])) / rgh if plateau.any() else float("nan"),
            "wall_s": result.summary["wall_time"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spacing", type=float, default=0.005)
    parser.add_argument("--end-time", type=float, default=1.0)
    parser.add_argument("--source", default="ddaf")
    parser.add_argument("--courant", type=float, default=0.05)
    parser.add_argument("--dt-factor", type=float, default=4.0)
    parser.add_argument("--growth", type=float, default=0.01)
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args()
    base = {"time__courant": args.courant,
            "time__dt_max": args.dt_factor * PAPER_SCHEME["time.dt_max_per_spacing"]
            * args.spacing,
            "time__dt_growth": args.growth}
    rows = [measure(control, args.spacing, args.end_time, args.source,
                    {**base, "time__dt_control": control})
            for control in ("courant", "smoothed", "quantised")]
    rows.append(measure("fixed (mean dt of courant)", args.spacing, args.end_time,
                        args.source, {"time__dt_fixed": rows[0]["mean_dt"]}))
    print(f"dam break, l0 = {args.spacing} m, {args.source}, C = {args.courant}, "
          f"dt_max = {args.dt_factor} x 0.01 s/m x l0, growth = {args.growth}")
    print(f"{'run':28s} {'steps':>6s} {'mean dt':>9s} {'changed':>8s} {'rms chg':>8s} "
          f"{'noise A (Pa)':>12s} {'plateau':>8s} {'wall s':>7s}")
    for r in rows:
        print(f"{r['run']:28s} {r['steps']:6d} {r['mean_dt']:9.3e} {r['changed_steps']:8.1%} "
              f"{r['rms_change']:8.2e} {r['noise_index_A']:12.1f} {r['plateau_rgh']:8.3f} "
              f"{r['wall_s']:7.1f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"settings": vars(args), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
