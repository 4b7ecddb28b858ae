"""Make sure the FMUs and the .ssp exist and are current before a command uses them."""

from __future__ import annotations

from pathlib import Path

from fivebar.controller import locations
from fivebar.ssp import system


def build_system_ssp(out: Path = system.SSP_PATH) -> Path:
    """Write build/ssp/FiveBarCrossing.ssp from the FMI 2.0 FMUs and the default scenario."""
    from fivebar.ssp.scenario import Scenario
    from fivebar.ssp.ssp_builder import build_ssp, system_parameters
    sc = Scenario()
    p = sc.parameters()
    scenario_values = {k: p[system.PLANT][k] for k in ("init.x", "init.y", "init.working_mode1",
                                                       "init.working_mode2")}
    return build_ssp(out, values=system_parameters(sc.set_name, scenario_values), stop_time=sc.t_end,
                     step=sc.step)


def shipped() -> dict[str, Path]:
    """The FMUs and the .ssp an installed wheel carries (built with the wheel); an error names a missing one."""
    found = {f"{'fmi3/' if v == 3 else ''}{system.COMPONENTS[c]}": system.fmu_path(c, v)
             for c in (system.PLANT, system.CONTROLLER) for v in (2, 3)}
    found["ssp"] = system.SSP_PATH
    for path in found.values():
        if not path.is_file():
            raise FileNotFoundError(f"this installed fivebar has no {path}: its wheel was built without it; "
                                    "reinstall fivebar-fmi")
    return found


def ensure_built(quiet: bool = True) -> dict[str, Path]:
    """Build what is missing or stale (incremental: a no-op when nothing changed), the .ssp included; in an
    installed package, the FMUs it ships (nothing is compiled at run time)."""
    if not locations.source_checkout():
        return shipped()
    import contextlib
    import sys
    from fivebar.build_scripts.build import build
    with contextlib.redirect_stdout(sys.stderr):  # what was rebuilt is a diagnostic: stdout stays the command's (--json)
        res = build(quiet=quiet)
    fmus = dict(res.fmus)
    if system.fmu_path(system.CONTROLLER).is_file():
        fmus["ssp"] = build_system_ssp()
    return fmus
