"""Temporal smoothing of estimates: averages small jitter, follows jumps at once, never
invents a pose for an unseen object, and validates its config."""
import math

import numpy as np
import pytest

from perception.detector import ObjectEstimate
from perception.geometry import yaw_quat
from perception.smoothing import PoseSmoother, SmoothingConfig


def est(x, t, yaw=0.0, visible=True):
    if not visible:
        return {"ball": ObjectEstimate.unseen("ball", t, "few pixels")}
    return {"ball": ObjectEstimate("ball", np.array([x, 0.0, 0.02]), yaw_quat(yaw), True, 20, t)}


def test_smoothing_averages_follows_jumps_and_passes_unseen():
    s = PoseSmoother(SmoothingConfig(alpha=0.5, max_jump=0.03, max_gap_s=0.5))
    assert s.update(est(0.40, 0.0))["ball"].pos[0] == pytest.approx(0.40)
    assert s.update(est(0.41, 0.1))["ball"].pos[0] == pytest.approx(0.405)     # averaged
    assert s.update(est(0.60, 0.2))["ball"].pos[0] == pytest.approx(0.60)      # jump: follow
    out = s.update(est(0.0, 0.3, visible=False))["ball"]
    assert not out.visible and np.all(np.isnan(out.pos))                       # no invention
    assert s.update(est(0.61, 1.0))["ball"].pos[0] == pytest.approx(0.61)      # gap: restart
    # Yaw: a small turn is averaged; a symmetric block's wrap (+89 -> -89 deg) restarts.
    s.reset()
    s.update(est(0.4, 0.0, yaw=math.radians(80)))
    q = s.update(est(0.4, 0.1, yaw=math.radians(88)))["ball"].quat
    assert 2 * math.degrees(math.atan2(q[2], q[3])) == pytest.approx(84, abs=0.5)
    q = s.update(est(0.4, 0.2, yaw=math.radians(-89)))["ball"].quat
    assert 2 * math.degrees(math.atan2(q[2], q[3])) == pytest.approx(-89, abs=1e-6)


@pytest.mark.parametrize("kw,field", [(dict(alpha=0.0), "alpha"), (dict(alpha=1.5), "alpha"),
                                      (dict(max_jump=-1.0), "max_jump"),
                                      (dict(max_gap_s=float("nan")), "max_gap_s")])
def test_smoothing_config_validation(kw, field):
    with pytest.raises(ValueError, match=field):
        SmoothingConfig(**kw)
