"""ssp.dgm_study (issue 22): the DGM's branch rules in the band compared on the closed loop.

The design's rule (nearest the reference pose) crosses the shipped dextar_like trajectory in the study's loop;
the study's command line refuses bad input in one line (exit status 2)."""

from __future__ import annotations

import pytest

from fivebar.ssp import dgm_study as ds


def test_the_study_runs_the_designs_rule_and_it_crosses():
    r = ds.run_case({"rule": "reference", "velocity": "fit", "eps": 0.2, "trajectory": "dextar_like",
                     "h_max": 5e-4, "settle_time": 0.3})
    assert r["crossed"] and r["peak_error_mm"] <= 0.2, r["reason"]


@pytest.mark.parametrize("argv,words", [(["--rules", "nearest"], "unknown 'nearest'"),
                                        (["--eps", "wide"], "a comma list of numbers"),
                                        (["--velocity", "kalman"], "unknown 'kalman'")])
def test_the_study_refuses_bad_input_in_one_line(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        ds.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert words in err[-1]
