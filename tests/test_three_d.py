"""3D end to end (issue 25): the reduced hydrostatic-3d study against rho g h."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from mpsflow.io import read_csv
from mpsflow.studies import run_study
from mpsflow.studies.hydrostatic_3d import ERROR_TARGET_PCT


def test_reduced_hydrostatic_3d_study_reads_rho_g_h_and_keeps_every_particle_in(
        tmp_path: Path) -> None:
    # l0 = 40 mm (972 fluid particles, 9 x 9 x 12), 0.3 s in the default scheme;
    # measured: p_P -0.1 % from rho g (H - l0/2 - z_P) over 0.2-0.3 s
    run_study("hydrostatic-3d", tmp_path, reduced=True, workers=1)
    table = read_csv(tmp_path / "table_hydrostatic_3d.csv")
    assert list(table["run"]) == ["l40"]
    assert table["fluid"][0] == 9 * 9 * 12
    assert abs(table["mean_error_pct"][0]) <= ERROR_TARGET_PCT, table["mean_error_pct"]
    assert table["through_wall"][0] == 0 and table["lost"][0] == 0
    assert np.isfinite(table["noise_index_p"][0])
    with Image.open(tmp_path / "hydrostatic_3d_pressure.png") as image:
        assert image.width > 300 and image.height > 200
