"""Metrics that rank source terms by numbers: errors, oscillation (noise) indices, surface height.

* ``average_error``: time mean of |p - p_exact| / p_exact (equations.md section 15).
* ``noise_index``: RMS of a time series minus its centred moving average over a
  window (default 0.05 s): the oscillation that a time average hides. Reported
  in the series' own unit.
* ``field_noise``: spatial RMS over fluid particles of p - rho g (H_top - y),
  the deviation of a pressure field from hydrostatics.
* ``surface_height``: robust free-surface height: the median over x-bins of the
  highest fluid particle in each bin (single splashed particles do not move it).
* ``first_peak``: arrival (first sample above a threshold) and the first impact
  peak (the largest sample within a window after the arrival) of a time series.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter1d

#: Default moving-average window of the noise index (s).
NOISE_WINDOW: float = 0.05


def average_error(series: np.ndarray, exact: float) -> float:
    """Time mean of |series - exact| / |exact|."""
    return float(np.mean(np.abs(series - exact)) / abs(exact))


def noise_index(time: np.ndarray, series: np.ndarray, window: float = NOISE_WINDOW) -> float:
    """RMS of ``series`` minus its centred moving average over ``window`` seconds.

    The series is assumed uniformly sampled (probe output interval); NaN samples
    (a dry probe) are dropped first.
    """
    keep = np.isfinite(series)
    t, x = time[keep], series[keep]
    if x.size < 3:
        return float("nan")
    step = float(np.median(np.diff(t)))
    size = max(3, int(round(window / step)) | 1)
    smooth = uniform_filter1d(x, size=size, mode="nearest")
    return float(np.sqrt(np.mean((x - smooth) ** 2)))


def field_noise(y: np.ndarray, pressure: np.ndarray, top: float, density: float,
                gravity: float) -> float:
    """Spatial RMS of p - rho g (top - y) over the given (fluid) particles (Pa)."""
    exact = density * gravity * (top - y)
    return float(np.sqrt(np.mean((pressure - exact) ** 2)))


def surface_height(x: np.ndarray, y: np.ndarray, lower: float, upper: float,
                   bin_width: float) -> float:
    """Median over x-bins in [lower, upper] of the highest particle's y."""
    edges = np.arange(lower, upper + 0.5 * bin_width, bin_width)
    index = np.digitize(x, edges) - 1
    tops = [y[index == k].max() for k in range(len(edges) - 1) if np.any(index == k)]
    return float(np.median(tops)) if tops else float("nan")


def first_peak(time: np.ndarray, series: np.ndarray, threshold: float, window: float
               ) -> tuple[float, float, float]:
    """(arrival time, peak time, peak value) of the first impact in ``series``.

    The arrival is the first sample above ``threshold``; the peak is the largest
    sample in [arrival, arrival + window]. All NaN when the series never exceeds
    the threshold.
    """
    above = np.flatnonzero(np.nan_to_num(series, nan=-np.inf) > threshold)
    if above.size == 0:
        return float("nan"), float("nan"), float("nan")
    arrival = float(time[above[0]])
    inside = np.flatnonzero((time >= arrival) & (time <= arrival + window))
    k = inside[int(np.nanargmax(series[inside]))]
    return arrival, float(time[k]), float(series[k])
