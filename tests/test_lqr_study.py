"""ssp.lqr_study: what docs/lqr_through_type2.md and the README claim for vertical_like planned with --criterion none
(t_s^T w_d(t*) far from 0: gravity): the LQR crosses without reaching the torque limit, the paper's CTC crosses at
the limit, the classic CTC stays at the limit beyond controller.metrics' 5 ms and does not cross."""

from __future__ import annotations

from fivebar.controller import metrics
from fivebar.controller import trajectory as trj
from fivebar.ssp import lqr_study


def test_without_the_criterion_the_lqr_crosses_vertical_like_below_the_torque_limit(fmu_build, tmp_path):
    csv = lqr_study.plan_without_criterion("vertical_like", tmp_path)
    assert trj.load(csv).meta["criterion"] == "none"
    rows = {r["law"]: r for r in lqr_study.run_laws(csv)}
    lqr, paper, classic = rows["lqr"], rows["paper"], rows["classic"]
    assert lqr["crossed"] and lqr["longest_saturation_ms"] == 0.0 and lqr["peak_tau"] < 0.75 * lqr["tau_max"], lqr
    assert paper["crossed"] and paper["peak_tau"] >= paper["tau_max"] * (1 - 1e-9), paper
    assert not classic["crossed"] and classic["longest_saturation_ms"] > metrics.SATURATION_WINDOW * 1e3, classic
    print(lqr_study.format_rows(list(rows.values())))
