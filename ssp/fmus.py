"""Make sure the FMUs and the .ssp exist and are current before a command uses them."""

from __future__ import annotations

from pathlib import Path

from ssp import system


def build_system_ssp(out: Path = system.SSP_PATH) -> Path:
    """Write build/ssp/FiveBarCrossing.ssp from the FMI 2.0 FMUs and the default scenario."""
    from ssp.scenario import Scenario
    from ssp.ssp_builder import build_ssp, system_parameters
    sc = Scenario()
    p = sc.parameters()
    scenario_values = {k: p[system.PLANT][k] for k in ("init.x", "init.y", "init.working_mode1",
                                                       "init.working_mode2")}
    return build_ssp(out, values=system_parameters(sc.set_name, scenario_values), stop_time=sc.t_end,
                     step=sc.step)


def ensure_built(quiet: bool = True) -> dict[str, Path]:
    """Build what is missing or stale (incremental: a no-op when nothing changed), the .ssp included."""
    import contextlib
    import sys
    from build_scripts.build import build
    with contextlib.redirect_stdout(sys.stderr):  # what was rebuilt is a diagnostic: stdout stays the command's (--json)
        res = build(quiet=quiet)
    fmus = dict(res.fmus)
    if system.fmu_path(system.CONTROLLER).is_file():
        fmus["ssp"] = build_system_ssp()
    return fmus
