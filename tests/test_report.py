"""The report's fusion section: the three-way comparison in words, and the shaded spans."""

import numpy as np

from isac_sim.report import _fusion_lines, _spans


def block(p90, ate):
    return {"p90_m": p90, "ate_rmse_m": ate}


def test_three_way_comparison_says_by_how_much_and_whether_fusion_helped():
    m = {"radio": block(27.0, 60.0), "vo": block(6.0, 4.0), "vo_sim3": block(1.0, 0.8),
         "fused": dict(block(0.3, 0.2), mode="tight", vo_source="clstm", resets=0,
                       scale_final=1.0, nees_pos_mean=3.1, nees_pos_inside95=0.95,
                       nis_mean=1.4, nis_expected=1.5, nis_inside95=0.94),
         "gating": {"all": dict(measurements=10, tp=2, fn=1, fp=1, precision=2 / 3,
                                recall=2 / 3, false_rejection_rate=1 / 7)}}
    text = "\n".join(_fusion_lines(m, plots=True))
    assert "fused p90 0.30 m vs radio-only 27.00 m: lower by 26.70 m (99 % less, 90.0x better)" in text
    assert "VO-only (metric) 6.00 m: lower by 5.70 m" in text
    assert "lower p90 than radio-only and VO-only alone" in text and "Acceptance" not in text
    assert "![consistency](plots/consistency.png)" in text
    assert "| all | 10 | 3 | 3 | 66.7 % | 66.7 % | 14.3 % |" in text
    m["fused"] = dict(m["fused"], p90_m=7.0)
    text = "\n".join(_fusion_lines(m, plots=False))
    assert "does not have a lower p90 than radio-only and VO-only" in text and "![" not in text
    assert "NOT lower (higher by 1.00 m)" in text
    assert "plot" not in text.split("does not have")[1].split("###")[0]   # no figures to cite
    assert "NLOS-only epochs" in text          # says where to look for why
    del m["vo"], m["vo_sim3"]                  # VO off: fused against radio-only alone
    text = "\n".join(_fusion_lines(m, plots=True))
    assert "The fused estimate has a lower p90 than radio-only." in text and "VO-only" not in \
        text.split("\n\n")[2]


def test_spans_of_true_runs_padded_by_half_a_step():
    t = np.arange(10) * 0.1
    mask = np.array([0, 1, 1, 0, 0, 0, 1, 0, 0, 1], bool)
    got = [(round(a, 3), round(b, 3)) for a, b in _spans(t, mask)]
    assert got == [(0.05, 0.25), (0.55, 0.65), (0.85, 0.95)]
