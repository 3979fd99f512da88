"""Threshold calibration: delta quantiles against brute force; a reduced run has its documented JSON keys."""
import json

import numpy as np
import pytest
from tests.helpers.experiments import load_experiment

cal = load_experiment("threshold_calibration")

KEYS = ("inside_share_at_0.27", "delta_95", "delta_99", "branch_time_s_at_delta_99", "collision_rate_at_0.27",
        "collision_rate_at_delta_99", "efficiency_mean_m_at_0.27", "efficiency_mean_m_at_delta_99")


@pytest.mark.parametrize("n", [1, 7, 100, 1001])
@pytest.mark.parametrize("keep", [0.95, 0.99])
def test_calibrated_delta_is_the_largest_keeping_the_share(n, keep):
    rng = np.random.default_rng(n)
    p = np.round(rng.random(n) ** 3, 4)  # ties included
    # brute force: the largest observed value delta with share(p >= delta) >= keep
    best = max(v for v in p if np.mean(p >= v) >= keep)
    d = cal.calibrated_delta(p, keep)
    assert d == cal.round_down(best)
    assert d <= best and cal.inside_share(p, d) >= keep


def test_round_down():
    assert cal.round_down(0.27) == 0.27
    assert cal.round_down(0.123987) == 0.123
    assert cal.round_down(3.14159e-5) == 3.14e-5
    assert cal.round_down(0.0) == 0.0
    for x in np.random.default_rng(0).random(200) ** 4:
        assert cal.round_down(x) <= x
    with pytest.raises(ValueError, match="delta"):
        cal.round_down(-1.0)


def test_cli_rejects_unknown_driver(capsys):
    assert cal.main(["--drivers", "nope", "--workers", "0", "--no-progress"]) == 2
    assert "valid drivers" in capsys.readouterr().err


@pytest.mark.slow
def test_reduced_run_has_the_issue_keys_and_adversary_stays_inside(tmp_path):
    res = cal.run(("adversarial", "beta-mismatch"), cal.REDUCED, workers=0, progress=False)
    json.dumps(res, allow_nan=False)
    for name, r in res["drivers"].items():
        assert set(KEYS) <= set(r), name
        assert r["delta_99"] <= r["delta_95"]
        assert r["inside_share_at_delta_99"] >= 0.99 and r["inside_share_at_delta_95"] >= 0.95
        assert 0.0 <= r["collision_rate_at_delta_99"] <= 1.0
    adv = res["drivers"]["adversarial"]
    assert adv["inside_share_at_0.27"] == 1.0 and adv["delta_99"] >= 0.27 - 1e-12
    assert res["drivers"]["beta-mismatch"]["inside_share_at_0.27"] < 1.0  # a noisier human leaves U^t
    path = cal.plot(res, tmp_path / "fig.png")
    assert path.stat().st_size > 1000
    assert "| adversarial |" in cal.to_markdown(res)
