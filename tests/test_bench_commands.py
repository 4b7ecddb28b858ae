"""`fivebar bench --section commands` / `campaign-memory`: whole processes, measured from outside; a command
that fails is an error with its last words, never a time."""

from __future__ import annotations

import pytest

from fivebar.ssp.bench import processes as bench_commands


def test_a_failing_command_is_an_error_with_its_reason_not_a_time():
    with pytest.raises(RuntimeError, match="no_such_command"):
        bench_commands.time_command(["no_such_command"])
    with pytest.raises(RuntimeError, match="exited 2"):
        bench_commands.peak_rss_mb(["campaign", "--runs", "0"])


def test_peak_rss_is_each_childs_own(tmp_path):
    # `plan --help` loads the planner's modules and numpy (30-34 MB; no scipy, CasADi or matplotlib since issue
    # 27); `--help` none of them (14 MB, tests/test_cli_bad_args.py). Measured second, --help would read as large if
    # the measure were the maximum over every child so far (RUSAGE_CHILDREN) instead of its own process's.
    heavy, _ = bench_commands.peak_rss_mb(["plan", "--help"], cwd=tmp_path)
    light, wall = bench_commands.peak_rss_mb(["--help"], cwd=tmp_path)
    assert light + 10 < heavy and wall > 0, (light, heavy)
    assert bench_commands.time_command(["--help"]) > 0
