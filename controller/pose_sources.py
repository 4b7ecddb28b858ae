"""The pose sources: one vocabulary for the CLI, the Python API, the FMU documentation and the tables.

A pose source is a pair of the controller FMU's integer parameters (design section 6, public API, kept as they
are): ``est.method`` (how the pose is estimated) and ``est.pose_source`` (what it is estimated from). Their
names are defined here and nowhere else; every other layer (ssp.scenario, ssp.study, the variable
table's descriptions, the estimators' log lines) reads this table.

    name          est.method  est.pose_source  what
    dgm           0           0                the paper's DGM from the encoders (branch continuity,
                                               filtered finite differences)
    ekf           1           0                the EKF on (x, x') from the encoders (the model's dynamics)
    external      1           1                the EKF on the external pose input (x_meas, y_meas)
    external-fd   0           1                the external pose input as it is, filtered finite differences
    fused         1           2                the EKF on the encoders that also takes the delayed, low-rate
                                               external sensor (x_cam, y_cam, cam_valid, cam_age) with a
                                               state history each late sample's correction is carried through
                                               (estimators.FusedEstimator)

In the project's system (ssp.system.CONNECTIONS) the external pose input (x_meas, y_meas) is wired to the plant's
true pose: an ideal external sensor; the sensor inputs (x_cam, y_cam, cam_valid, cam_age) to the plant's camera,
which the scenarios switch on (cam.enabled = 1) for ``fused`` only (CAMERA_ON).
"""

from __future__ import annotations

from dataclasses import dataclass

# est.method codes
METHOD_DGM, METHOD_EKF = 0, 1
# est.pose_source codes
FROM_ENCODERS, FROM_EXTERNAL, FROM_FUSED = 0, 1, 2

METHOD_CODES = {METHOD_DGM: "the paper's DGM (branch continuity, filtered finite differences)",
                METHOD_EKF: "EKF on (x, x') with the model's forward dynamics"}
POSE_SOURCE_CODES = {FROM_ENCODERS: "the encoders (q11_meas, q21_meas)",
                     FROM_EXTERNAL: "the external pose input (x_meas, y_meas)",
                     FROM_FUSED: "the encoders and the delayed external sensor (x_cam, y_cam, cam_valid, cam_age)"}

# Names this vocabulary replaced: an error message points from them to the current name.
RENAMED = {"ours": "ekf", "exact": "external", "paper-dgm": "dgm", "ours-ekf": "ekf", "external-ekf": "external"}


@dataclass(frozen=True)
class PoseSource:
    name: str
    method: int  # est.method
    pose_source: int  # est.pose_source
    description: str


POSE_SOURCES: dict[str, PoseSource] = {p.name: p for p in (
    PoseSource("dgm", METHOD_DGM, FROM_ENCODERS, "the paper's DGM from the encoders"),
    PoseSource("ekf", METHOD_EKF, FROM_ENCODERS, "EKF from the encoders"),
    PoseSource("external", METHOD_EKF, FROM_EXTERNAL, "EKF on the external pose input"),
    PoseSource("external-fd", METHOD_DGM, FROM_EXTERNAL, "the external pose input, finite-difference velocity"),
    PoseSource("fused", METHOD_EKF, FROM_FUSED, "EKF on the encoders and the delayed external sensor"),
)}
NAMES = tuple(POSE_SOURCES)
# The pose sources that need the plant's external sensor: a scenario switches it on (cam.enabled = 1) for them.
CAMERA_ON = frozenset({"fused"})


def get(name: str) -> PoseSource:
    """The pose source called name; a clear error for an unknown or renamed one."""
    try:
        return POSE_SOURCES[name]
    except KeyError:
        hint = f" ('{name}' is now called '{RENAMED[name]}')" if name in RENAMED else ""
        raise ValueError(f"unknown pose source '{name}'{hint}: known are {', '.join(NAMES)}") from None


def codes(name: str) -> tuple[int, int]:
    """(est.method, est.pose_source) of a pose source name."""
    p = get(name)
    return p.method, p.pose_source


def name_of(method: int, pose_source: int) -> str:
    """The name of (est.method, est.pose_source)."""
    for p in POSE_SOURCES.values():
        if (p.method, p.pose_source) == (int(method), int(pose_source)):
            return p.name
    raise ValueError(f"est.method = {method}, est.pose_source = {pose_source} is no pose source "
                     f"(known: {', '.join(f'{p.name} = ({p.method}, {p.pose_source})' for p in POSE_SOURCES.values())})")


def fmu_doc(parameter: str) -> str:
    """The description of est.method / est.pose_source for the variable table: codes and the names they form."""
    table = METHOD_CODES if parameter == "est.method" else POSE_SOURCE_CODES
    what = "pose estimator" if parameter == "est.method" else "pose measurement"
    field = "method" if parameter == "est.method" else "pose_source"
    parts = []
    for code, text in table.items():
        names = [p.name for p in POSE_SOURCES.values() if getattr(p, field) == code]
        parts.append(f"{code} {text}")
        parts[-1] += f" [{', '.join(names)}]"
    return (f"{what}: " + "; ".join(parts) + ". Pose sources (est.method, est.pose_source): "
            + ", ".join(f"{p.name} = ({p.method}, {p.pose_source})" for p in POSE_SOURCES.values()))


__all__ = ["PoseSource", "POSE_SOURCES", "NAMES", "get", "codes", "name_of", "fmu_doc", "METHOD_DGM", "METHOD_EKF",
           "FROM_ENCODERS", "FROM_EXTERNAL", "FROM_FUSED", "RENAMED", "CAMERA_ON"]
