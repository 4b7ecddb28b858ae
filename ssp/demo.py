"""`fivebar demo`, the main job: build what is missing, co-simulate the default A -> B -> A crossing with the
paper's law, the classic law and the multimodel law (and the standing robot vertical_like's own crossing with
the paper's law), print one table and the comparison of every law (ssp.law_comparison), and write the plots and
an HTML page to results/."""

from __future__ import annotations

from pathlib import Path

from fivebar.ssp.run import ScenarioRun
from fivebar.ssp.scenario import VERTICAL_TRAJECTORY, WD_TRAJECTORY, Scenario


def demo_scenarios(base: Scenario | None = None, own_robot: bool = False) -> list[Scenario]:
    """The demo's runs: the three laws with our estimator, the paper's own DGM estimator, and the multimodel
    law on the trajectory planned for it (w_d = 0); last, vertical_like (dextar_like standing, gravity -y) on
    its own crossing with the paper's law and our estimator. `own_robot` (``--params``/``--trajectory``): the
    first four only, on the base's robot and trajectory (a w_d = 0 trajectory is planned per robot)."""
    base = base or Scenario()
    if own_robot:
        return [base.with_(law=law, estimator=est) for law, est in
                (("paper", "ekf"), ("classic", "ekf"), ("multimodel", "ekf"), ("paper", "dgm"))]
    return [base.with_(law="paper", estimator="ekf"),
            base.with_(law="classic", estimator="ekf"),
            base.with_(law="multimodel", estimator="ekf"),
            base.with_(law="paper", estimator="dgm"),
            base.with_(law="multimodel", estimator="ekf", trajectory=WD_TRAJECTORY),
            base.with_(law="paper", estimator="ekf", trajectory=VERTICAL_TRAJECTORY, params="vertical_like")]


# The DGM's limit, shown in words under the table: the controller's distal lengths 0.1 mm long (uncalibrated)
BIAS_LENGTH = 1e-4  # m


def bias_scenario(base: Scenario | None = None) -> Scenario:
    """The paper's DGM row with the controller's distal lengths BIAS_LENGTH long: it crosses as planned and
    settles off the goal (the DGM of a wrong model, no model to average the bias away)."""
    base = (base or Scenario()).with_(law="paper", estimator="dgm")
    ctrl = base.parameters()["controller"]
    return base.with_(controller_overrides={**dict(base.controller_overrides),
                                            **{k: float(ctrl[k]) + BIAS_LENGTH for k in ("leg1.ld", "leg2.ld")}})


def bias_sentence(run: ScenarioRun) -> str:
    m = run.metrics
    modes = "as planned" if m.modes_ok else f"NOT as planned {list(m.mode_sequence)}"
    return (f"paper / dgm with the controller's distal lengths {BIAS_LENGTH * 1e3:.1f} mm long (uncalibrated): "
            f"assembly modes {modes}, settles {m.final_error * 1e3:.3f} mm from the goal: the DGM's bias from "
            "uncalibrated lengths (the estimate is the wrong model's geometry of the encoders; `fivebar campaign "
            "--calibrate` identifies the lengths first)")


def row_label(sc: Scenario) -> str:
    traj = "w_d=0 traj" if Path(sc.trajectory).stem.endswith("_wd") else "t_s traj"
    robot = "" if sc.set_name == "dextar_like" else f" ({sc.set_name})"
    return f"{sc.law} / {sc.estimator} / {traj}{robot}"


def format_table(runs: list[ScenarioRun], bias: ScenarioRun | None = None) -> str:
    head = (f"{'law / pose estimate / trajectory':<52}{'crossed':>8}{'peak err':>10}{'RMS err':>9}{'peak|tau|':>10}"
            f"{'est err':>9}{'wall':>7}{'RT x':>7}")
    units = f"{'':<52}{'':>8}{'[mm]':>10}{'[mm]':>9}{'[N m]':>10}{'[mm]':>9}{'[s]':>7}{'':>7}"
    lines = [head, units]
    for r in runs:
        m = r.metrics
        lines.append(f"{row_label(r.scenario):<52}{'yes' if m.crossed else 'NO':>8}{m.peak_error * 1e3:>10.3f}"
                     f"{m.rms_error * 1e3:>9.3f}{m.peak_tau:>10.3f}{m.estimate_peak_error * 1e3:>9.3f}"
                     f"{r.result.wall_time:>7.2f}{r.result.real_time_factor:>7.0f}")
    for r in runs:
        if not r.metrics.crossed:
            lines.append(f"  {row_label(r.scenario)}: {r.metrics.reason}")
    if bias is not None:
        lines.append(f"  {bias_sentence(bias)}")
    lines.append("crossed = controller.metrics (design section 11): modes as planned, no controller fault, |tau| not "
                 "at the limit > 5 ms, error < 5 mm around each crossing, settled within 0.1 mm; errors vs the true "
                 "plant pose")
    return "\n".join(lines)


