"""plant.workspace (Type 2 curves, reach, Type 1, degenerate set), plant.plots and plant.summary."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.plant import plots
from fivebar.plant import summary
from fivebar.plant import workspace as ws
from fivebar.ssp.cli import plot as plot_cmd
from fivebar.ssp.cli import summary as summary_cmd

P = params.dextar_like()
P_UNEQUAL = P.replace(**{"leg1.lp": 0.1, "leg2.ld": 0.07, "leg2.dist.c": 0.035})
CASES = [(p, wm) for p in (P, P_UNEQUAL) for wm in ws.WORKING_MODES]
IDS = [f"{name}{wm[0]:+d}{wm[1]:+d}" for name in ("dextar", "unequal") for wm in ws.WORKING_MODES]


@pytest.mark.parametrize("p, wm", CASES, ids=IDS)
def test_type2_curves_have_kappa_zero_at_every_point_and_are_ordered(p, wm):
    curves = ws.type2_locus(p, wm)
    assert curves
    for c in curves:
        assert c.ndim == 2 and c.shape[1] == 2 and len(c) > 50
        steps = np.hypot(*np.diff(c, axis=0).T)
        assert steps.max() < 1e-3  # ordered: consecutive points are neighbours on the curve
        for x in c:
            qa = kin.igm(p, x, wm)  # reachable, in these working modes
            assert abs(kin.kappa(p, qa, x)) < 1e-6
            assert kin.working_modes(p, qa, x) == wm
            # a Type 2 point, not a degenerate one: the elbows are apart
            e1, e2 = kin.elbows(p, qa)
            assert np.hypot(*(e2 - e1)) > 0.5 * abs(p.leg1.ld - p.leg2.ld)


@pytest.mark.parametrize("p, wm", CASES, ids=IDS)
def test_assembly_mode_changes_across_each_type2_curve(p, wm):
    """Stepping 0.2 mm off the curve along t_s on either side gives opposite signs of kappa."""
    for c in ws.type2_locus(p, wm):
        for x in c[len(c) // 4: 3 * len(c) // 4: max(1, len(c) // 20)]:
            qa = kin.igm(p, x, wm)
            if min(map(abs, kin.leg_type1_measures(p, qa, x))) < 0.05:
                continue
            ts = kin.t_s(kin.A_r(p, qa, x))
            k_plus = ws.kappa_at(p, x + 2e-4 * ts, wm)
            k_minus = ws.kappa_at(p, x - 2e-4 * ts, wm)
            assert k_plus * k_minus < 0


def test_unequal_distal_lengths_add_the_folded_type2_branch_and_no_degenerate_set():
    assert ws.degenerate_configurations(P_UNEQUAL) == []
    folded = 0
    for wm in ws.WORKING_MODES:
        for c in ws.type2_locus(P_UNEQUAL, wm):
            x = c[len(c) // 2]
            qa = kin.igm(P_UNEQUAL, x, wm)
            p1, p2 = kin.passive_angles(P_UNEQUAL, qa, x)
            if math.cos(p2 - p1) > 0:  # distal links pointing the same way
                folded += 1
                e1, e2 = kin.elbows(P_UNEQUAL, qa)
                assert abs(np.hypot(*(e2 - e1)) - 0.02) < 1e-9
    assert folded >= 4


def test_degenerate_set_exists_only_for_equal_distal_lengths_and_has_coincident_elbows():
    sets = ws.degenerate_configurations(P, (-1, 1))
    assert len(sets) == 2  # above and below the base
    for dset in sets:
        e1, e2 = kin.elbows(P, dset.qa)
        np.testing.assert_allclose(e1, dset.elbow, atol=1e-15)
        np.testing.assert_allclose(e2, dset.elbow, atol=1e-15)
        with pytest.raises(kin.DegenerateError):
            kin.dgm(P, dset.qa, 1)
        for arc in dset.arcs:
            for x in arc[::10]:
                assert abs(np.hypot(*(x - dset.elbow)) - P.leg1.ld) < 1e-12
                if ws.type1_measure(P, x, (-1, 1)) > 1e-3:
                    assert abs(ws.kappa_at(P, x, (-1, 1))) < 1e-9  # kappa = 0 there too (p1 = p2)
    # the degenerate elbow points are the intersections of the proximal circles
    ys = sorted(d.elbow[1] for d in sets)
    h = math.sqrt(0.09 ** 2 - 0.059 ** 2)
    np.testing.assert_allclose(ys, [-h, h], atol=1e-15)


def test_reachable_area_is_the_lens_of_the_two_outer_circles():
    R, d = 0.18, 0.118  # l_p = l_d: the inner radii are zero
    lens = 2 * R * R * math.acos(d / (2 * R)) - 0.5 * d * math.sqrt(4 * R * R - d * d)
    assert ws.reachable_area(P) == pytest.approx(lens, rel=2e-3)


def test_reach_and_type1_margin_are_signed_distances_to_the_annuli():
    a11 = np.array([-0.059, 0.0])
    on_outer = a11 + 0.18 * kin.u(0.5)  # inside leg 2's reach
    assert ws.type1_margin(P, on_outer) == pytest.approx(0.0, abs=1e-15)
    assert ws.is_reachable(P, np.array([0.0, 0.12]))
    assert not ws.is_reachable(P, np.array([0.0, 0.2]))
    assert ws.type1_margin(P, np.array([0.0, 0.2])) == pytest.approx(0.18 - math.hypot(0.059, 0.2))
    # vectorised: the same on an array
    pts = np.array([[0.0, 0.12], [0.0, 0.2], [0.3, 0.0]])
    np.testing.assert_array_equal(ws.is_reachable(P, pts), [True, False, False])
    # P_UNEQUAL has a hole around A21 (|0.09 - 0.07| = 0.02 m)
    assert not ws.is_reachable(P_UNEQUAL, np.array([0.059 + 0.01, 0.0]))


def test_kappa_grid_equals_the_pointwise_igm():
    rng = np.random.default_rng(31)
    X, Y = rng.uniform(-0.12, 0.12, 300), rng.uniform(-0.18, 0.18, 300)
    for wm in ws.WORKING_MODES:
        K = ws.kappa_grid(P_UNEQUAL, X, Y, wm)
        for x, y, k in zip(X, Y, K):
            if ws.is_reachable(P_UNEQUAL, np.array([x, y])):
                assert k == pytest.approx(ws.kappa_at(P_UNEQUAL, np.array([x, y]), wm), abs=1e-12)
            else:
                assert np.isnan(k)


def test_distance_to_curves_is_zero_on_the_locus():
    curves = ws.type2_locus(P, (-1, 1))
    assert ws.distance_to_curves(curves[0][100], curves) < 1e-15
    assert ws.distance_to_curves(np.array([0.0, 0.12]), curves) == pytest.approx(0.12 - 0.0845, abs=2e-4)


def _parse(module, argv):
    ap = argparse.ArgumentParser()
    module.add_arguments(ap)
    return ap.parse_args(argv)


def test_plot_workspace_command_writes_a_png(tmp_path):
    out = tmp_path / "sub" / "workspace.png"
    assert plot_cmd.run(_parse(plot_cmd, ["workspace", "--working-modes", "+1,-1", "--out", str(out)])) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    out4 = tmp_path / "all.png"
    assert plot_cmd.run(_parse(plot_cmd, ["workspace", "--out", str(out4)])) == 0
    assert out4.stat().st_size > len(data)


def test_working_modes_argument_is_validated():
    assert plots.parse_working_modes("+1,-1") == (1, -1)
    with pytest.raises(argparse.ArgumentTypeError, match="'1,0'"):
        plots.parse_working_modes("1,0")


def test_summary_json_reports_area_locus_and_sample(capsys):
    assert summary_cmd.run(_parse(summary_cmd, ["--json"])) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["parameters"]["leg1.lp"] == {"value": 0.09, "unit": "m"}
    assert s["parameters"]["leg1.fv"]["unit"] == "N m s/rad"
    assert s["workspace"]["area_m2"] == pytest.approx(ws.reachable_area(P))
    loc = s["type2_locus"]["-1,+1"]
    assert loc["curves"] == 1 and loc["y_range_m"][1] == pytest.approx(0.0845, abs=1e-4)
    assert s["masses_kg"]["total_moving"] == pytest.approx(0.41)
    assert s["sample"]["configuration"] == "regular" and s["sample"]["cond_M_full"] > 1
    assert summary_cmd.run(_parse(summary_cmd, [])) == 0
    assert "reachable area" in capsys.readouterr().out


def test_draw_workspace_scales_to_millimetres_for_paths_in_mm():
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2)
    loci = plots.draw_workspace(a1, P, (-1, 1), grid=60, legend=False)
    plots.draw_workspace(a2, P, (-1, 1), grid=60, legend=False, scale=1e3)
    np.testing.assert_allclose(np.array(a2.get_xlim()), 1e3 * np.array(a1.get_xlim()))
    assert a2.get_xlabel() == "x [mm]"
    red = [ln for ln in a2.get_lines() if ln.get_color() == plots.COLOR_TYPE2]
    np.testing.assert_allclose(red[0].get_xydata(), 1e3 * loci["type2"][0])
    plt.close(fig)


@pytest.mark.parametrize("wm", ws.WORKING_MODES)
def test_traced_curves_are_the_whole_zero_set_of_kappa_on_a_grid(wm):
    """Every grid edge across which kappa changes sign lies next to a traced curve (unequal distal lengths:
    no degenerate arcs, so kappa = 0 only on the Type 2 locus)."""
    (xmin, xmax), (ymin, ymax) = ws.bounding_box(P_UNEQUAL)
    xs, ys = np.linspace(xmin, xmax, 121), np.linspace(ymin, ymax, 181)
    h = max(xs[1] - xs[0], ys[1] - ys[0])
    X, Y = np.meshgrid(xs, ys)
    K = ws.kappa_grid(P_UNEQUAL, X, Y, wm)
    curves = ws.type2_locus(P_UNEQUAL, wm)
    crossings = 0
    for ka, kb, xa, ya, xb, yb in ((K[:, :-1], K[:, 1:], X[:, :-1], Y[:, :-1], X[:, 1:], Y[:, 1:]),
                                   (K[:-1], K[1:], X[:-1], Y[:-1], X[1:], Y[1:])):
        sel = np.nonzero(ka * kb < 0)
        for i, j in zip(*sel):
            mid = np.array([0.5 * (xa[i, j] + xb[i, j]), 0.5 * (ya[i, j] + yb[i, j])])
            assert ws.distance_to_curves(mid, curves) < h, mid
            crossings += 1
    assert crossings > 100


def test_demo_entry_points_write_the_plot_and_the_summary(tmp_path):
    out = plots.write_workspace_plot(tmp_path / "ws.png", "dextar_like", (-1, 1))
    assert out.stat().st_size > 20_000
    text = summary.format_summary(summary.model_summary("dextar_like"))
    assert "reachable area" in text and "(-1,+1)" in text
