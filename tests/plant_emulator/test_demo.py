import math

import numpy as np

from plant_emulator import PlantParams
from plant_emulator.demo import DEFAULT_POLES, balance_run, linearise, main, open_loop_fall, place


def test_placed_gains_give_the_requested_poles():
    a, b = linearise(PlantParams())
    k = place(a, b, DEFAULT_POLES)
    got = np.sort(np.linalg.eigvals(a - b @ k.reshape(1, 3)).real)
    assert np.allclose(got, np.sort(DEFAULT_POLES), rtol=1e-6)


def test_open_loop_falls_and_closed_loop_balances(capsys):
    t_fall = open_loop_fall()
    assert t_fall is not None and 0.3 < t_fall < 1.5
    assert main() == 0
    out = capsys.readouterr().out
    assert "fell at" in out and "RMSE" in out


def test_rig_like_rmse_in_paper_band_ideal_below():
    rig = balance_run("rig-like", seed=3)
    ideal = balance_run("ideal", seed=3)
    assert rig.fell_at is None and 0.3 < rig.rmse_measured_deg < 0.5
    assert ideal.rmse_deg < rig.rmse_deg
    assert math.isclose(ideal.max_lean_deg, 1.5, rel_tol=1e-6)
