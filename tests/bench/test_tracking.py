"""Item 2: tracking runs through the lead's harness; findings name who beats PMPC and why."""

from __future__ import annotations

import pytest

from pmpc_offboard.bench.tracking import (
    NMPC_NAME,
    TrackingConfig,
    findings,
    markdown,
    run_tracking_benchmark,
)
from pmpc_offboard.errors import ConfigError


def _m(post: float) -> dict[str, object]:
    return {"rmse_m": {"full": post, "post_change": post}}


def test_findings_ratio_to_oracle_and_the_reason_for_a_loss() -> None:
    # GIVEN PMPC 1.2x the oracle and beaten by the cascade on a 2 m/s reference
    result = {
        "config": {"velocity_limit_m_s": [1.0, 1.0, 1.0]},
        "reference_peak_speed_m_s": {"circle": 2.0},
        "references": {"circle": {"pmpc": _m(0.6), "oracle_mpc": _m(0.5),
                                  "nominal_mpc": _m(0.9), "px4_cascade": _m(0.3)}},
    }
    f = findings(result)["circle"]
    assert f["ratio_to_oracle"] == pytest.approx(1.2)
    assert f["within_1_3x_oracle"] is True
    assert f["baselines_better_than_pmpc"] == ["px4_cascade"]
    assert f["better_than_every_baseline_except_oracle"] is False
    assert "velocity limit" in f["why"]


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="references"):
        TrackingConfig(references=("spiral",))
    with pytest.raises(ConfigError, match="controllers"):
        TrackingConfig(controllers=("lqr",))


def test_short_run_through_the_harness() -> None:
    pytest.importorskip("casadi")
    cfg = TrackingConfig(references=("helix",), controllers=("nominal_mpc", NMPC_NAME),
                         duration_s=1.0, horizon=5)
    r = run_tracking_benchmark(cfg)
    per = r["references"]["helix"]
    assert set(per) == {"nominal_mpc", NMPC_NAME}
    for m in per.values():
        assert m["step_time_ms"]["p50"] > 0.0
        assert m["fallbacks"] == 0
    assert r["reference_peak_speed_m_s"]["helix"] > 0.0
    assert "casadi_nmpc" in markdown(r)
