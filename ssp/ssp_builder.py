"""Build and read `FiveBarCrossing.ssp` (SSP 1.0): both FMI 2.0 FMUs, every connection, one parameter set
(.ssv) per component, and a default experiment.

The values come from one place (the parameter data file through `system_parameters`, plus the scenario); each
component's SSV holds exactly the names that component has as parameters: the shared model parameters appear in
both, the plant's initial pose and solver only in the plant's, the gains only in the controller's. No set names a
variable its component lacks, because OMSimulator applies a set only up to the first unknown name (libcosim
would warn about each). FMPy's `simulate_ssp` ignores bindings altogether, so `read_ssp` reads the SSVs and the
runner applies them.

Tool annotations (other tools ignore foreign annotations, as SSP requires): the OSP one on the default experiment
(libcosim's step) and OpenModelica's inside `ssd:System` (`oms:SimulationInformation` with a `FixedStepMaster`),
without which OMSimulator cannot import the system.
"""

from __future__ import annotations

import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from fmpy import read_model_description

from fivebar.build_scripts.version import GENERATION_TOOL, VERSION
from fivebar.controller import lqr, tempdirs
from fivebar.ssp import system

NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}


def ssv_name(component: str) -> str:
    """The parameter set bound to one component, under resources/ (FiveBarPlant.ssv, FiveBarController.ssv)."""
    return f"{system.COMPONENTS[component]}.ssv"


_XML_TYPE = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean", "String": "String"}


@dataclass
class SSPSpec:
    """What an .ssp holds, extracted to a temporary folder."""

    fmus: dict[str, Path]
    connections: list[tuple[str, str, str, str]]
    parameters: dict[str, dict[str, object]]  # per component, only the names that component has
    start_time: float
    stop_time: float | None
    step: float | None
    tmpdir: str


def _fmt(value: object, vtype: str) -> str:
    if vtype == "Real":
        return repr(float(value))
    if vtype in ("Integer", "Enumeration"):
        return str(int(value))
    if vtype == "Boolean":
        return "true" if value else "false"
    return str(value)


def system_parameters(robot: object = "dextar_like", scenario: dict[str, object] | None = None) -> dict[str, object]:
    """Every parameter the system sets: the parameter set's (a name, a TOML path or a set: plant.params.resolve)
    model, sensor, control and solver values plus the scenario (initial pose and working modes of the
    trajectory)."""
    from fivebar.plant import params as parameters
    ps = parameters.resolve(robot)
    values: dict[str, object] = dict(ps.flat())
    values.pop("ctrl.period", None)  # the communication step, not an FMU parameter
    values.update(scenario or {})
    return values


def build_ssp(out: str | Path = system.SSP_PATH, plant_fmu: str | Path | None = None,
              controller_fmu: str | Path | None = None, values: dict[str, object] | None = None,
              stop_time: float = 5.0, step: float = 1e-3) -> Path:
    """Write the .ssp; every parameter in `values` must exist in at least one FMU."""
    out = Path(out)
    fmus = {system.PLANT: Path(plant_fmu or system.fmu_path(system.PLANT)),
            system.CONTROLLER: Path(controller_fmu or system.fmu_path(system.CONTROLLER))}
    mds = {name: read_model_description(str(path), validate=False) for name, path in fmus.items()}
    variables = {name: {v.name: v for v in md.modelVariables} for name, md in mds.items()}
    values = dict(values if values is not None else system_parameters())

    per_comp: dict[str, dict[str, str]] = {c: {} for c in fmus}  # component -> name -> SSV type
    for name in values:
        owners = [c for c in variables if name in variables[c]]
        if not owners:
            raise KeyError(f"parameter '{name}' exists in neither FMU")
        for c in owners:
            v = variables[c][name]
            if v.causality != "parameter":
                raise KeyError(f"'{name}' is a {v.causality} of {c}, not a parameter")
            per_comp[c][name] = _XML_TYPE[v.type]

    ssvs = {}
    for comp, names in per_comp.items():
        ssv = ['<?xml version="1.0" encoding="UTF-8"?>',
               f'<ssv:ParameterSet xmlns:ssv="{NS["ssv"]}" version="1.0" name="{system.COMPONENTS[comp]}">',
               "  <ssv:Parameters>"]
        for name, vtype in names.items():
            ssv.append(f"    <ssv:Parameter name={quoteattr(name)}><ssv:{vtype} "
                       f"value={quoteattr(_fmt(values[name], vtype))}/></ssv:Parameter>")
        ssv += ["  </ssv:Parameters>", "</ssv:ParameterSet>", ""]
        ssvs[comp] = ssv

    conn_names = {c: {"input": set(), "output": set()} for c in fmus}
    for s, a, d, b in system.CONNECTIONS:
        conn_names[s]["output"].add(a)
        conn_names[d]["input"].add(b)

    ssd = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<ssd:SystemStructureDescription xmlns:ssc="{NS["ssc"]}" xmlns:ssd="{NS["ssd"]}" '
           f'xmlns:osp="{NS["osp"]}" xmlns:oms="{NS["oms"]}" version="1.0" name="FiveBarCrossing" '
           f'fileversion="{VERSION}" generationTool="{GENERATION_TOOL}">',  # SSP 1.0's top-level metadata
           '  <ssd:System name="FiveBarCrossing" description="Five-bar plant and Cartesian CTC crossing a Type 2 '
           'singularity">',
           "    <ssd:Elements>"]
    for comp, path in fmus.items():
        ssd.append(f'      <ssd:Component name="{comp}" type="application/x-fmu-sharedlibrary" '
                   f'source="resources/{path.name}">')
        ssd.append("        <ssd:Connectors>")
        for kind in ("input", "output"):
            for cname in sorted(conn_names[comp][kind]):
                if cname not in variables[comp]:
                    raise KeyError(f"connection endpoint {comp}.{cname} is not a variable of {path.name}")
                ctype = _XML_TYPE[variables[comp][cname].type]  # Real, or Integer (cam_valid)
                ssd.append(f'          <ssd:Connector name="{cname}" kind="{kind}"><ssc:{ctype}/></ssd:Connector>')
        ssd.append("        </ssd:Connectors>")
        ssd.append("        <ssd:ParameterBindings>")
        ssd.append(f'          <ssd:ParameterBinding source="resources/{ssv_name(comp)}"/>')
        ssd.append("        </ssd:ParameterBindings>")
        ssd.append("      </ssd:Component>")
    ssd.append("    </ssd:Elements>")
    ssd.append("    <ssd:Connections>")
    for s, a, d, b in system.CONNECTIONS:
        ssd.append(f'      <ssd:Connection startElement="{s}" startConnector="{a}" endElement="{d}" '
                   f'endConnector="{b}"/>')
    ssd += ["    </ssd:Connections>",
            "    <ssd:Annotations>",
            '      <ssc:Annotation type="org.openmodelica">',
            "        <oms:Annotations>",
            "          <oms:SimulationInformation>",
            f'            <oms:FixedStepMaster description="oms-ma" stepSize="{step!r}"/>',
            "          </oms:SimulationInformation>",
            "        </oms:Annotations>",
            "      </ssc:Annotation>",
            "    </ssd:Annotations>",
            "  </ssd:System>",
            f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{stop_time!r}">',
            "    <ssd:Annotations>",
            '      <ssc:Annotation type="com.opensimulationplatform">',
            f'        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{step!r}"/></osp:Algorithm>',
            "      </ssc:Annotation>",
            "    </ssd:Annotations>",
            "  </ssd:DefaultExperiment>",
            "</ssd:SystemStructureDescription>", ""]

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".ssp.tmp")
    def entry(name: str) -> zipfile.ZipInfo:  # fixed dates: the same inputs give the same bytes
        info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
        info.compress_type = zipfile.ZIP_DEFLATED
        return info

    with zipfile.ZipFile(tmp, "w") as zf:
        zf.writestr(entry("SystemStructure.ssd"), "\n".join(ssd))
        for comp, ssv in ssvs.items():
            zf.writestr(entry(f"resources/{ssv_name(comp)}"), "\n".join(ssv))
        for path in fmus.values():
            zf.writestr(entry(f"resources/{path.name}"), path.read_bytes())
    tmp.replace(out)
    return out


def read_ssp(path: str | Path = system.SSP_PATH) -> SSPSpec:
    """Extract an .ssp and read its components, connections, bound parameters and default experiment."""
    from fmpy.ssp.ssd import read_ssd, read_ssv
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found (run `fivebar build`)")
    tmp = str(tempdirs.new_dir("ssp"))
    try:
        with zipfile.ZipFile(path) as zf:
            zf.extractall(tmp)
        ssd = read_ssd(str(path))  # validates against the SSP 1.0 schema
        fmus, params = {}, {}
        for comp in ssd.system.elements:
            fmus[comp.name] = Path(tmp) / comp.source
            md = read_model_description(str(fmus[comp.name]), validate=False)
            known = {v.name: v for v in md.modelVariables}
            values: dict[str, object] = {}
            for binding in comp.parameterBindings:
                if binding.source is None:
                    continue
                pset = read_ssv(str(Path(tmp) / binding.source))
                for p in pset.parameters:
                    v = known.get(p.name)
                    if v is None or v.causality != "parameter":
                        # OMSimulator would stop applying the set here, libcosim warn: refuse it outright
                        raise ValueError(f"{binding.source} bound to {comp.name} sets '{p.name}', which is not a "
                                         f"parameter of {comp.source}")
                    values[p.name] = _parse(p.value, v.type)
            params[comp.name] = values
        conns = [(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections]
        start, stop, step = _default_experiment(Path(tmp) / "SystemStructure.ssd")
        spec = SSPSpec(fmus, conns, params, start, stop, step, tmp)
        tempdirs.own(spec, tmp)  # the folder goes with the spec (or earlier, when a simulation's close() removes it)
        return spec
    except Exception:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _default_experiment(ssd_path: Path) -> tuple[float, float | None, float | None]:
    """(startTime, stopTime, OSP baseStepSize) of the SSD's DefaultExperiment (FMPy's reader drops them)."""
    import xml.etree.ElementTree as ET
    exp = ET.parse(ssd_path).getroot().find(f"{{{NS['ssd']}}}DefaultExperiment")
    if exp is None:
        return 0.0, None, None
    algo = exp.find(f".//{{{NS['osp']}}}FixedStepAlgorithm")
    stop = exp.get("stopTime")
    return (float(exp.get("startTime", 0.0)), float(stop) if stop else None,
            float(algo.get("baseStepSize")) if algo is not None else None)


def _parse(text: str, vtype: str) -> object:
    if vtype == "Real":
        return float(text)
    if vtype in ("Integer", "Enumeration"):
        return int(text)
    if vtype == "Boolean":
        return text.strip().lower() in ("true", "1")
    return text


# ------------------------------------------------------------------------------------- a user's robot (issue 21)

def _controller_with_trajectory(fmu: Path, csv: Path, into: Path) -> Path:
    """A copy of the controller FMU in `into` whose default trajectory (resources/default_crossing.csv and its
    sidecar, what ref.file = "" plays) is `csv`: the .ssp carries it, no path on the user's disk. Not a ref.file
    in the SSV: OMSimulator v3 refuses String parameters in a parameter set ("Unknown ParameterBinding-type")."""
    added = {"resources/default_crossing.csv": csv, "resources/default_crossing.json": csv.with_suffix(".json")}
    gains = lqr.schedule_path(csv)  # ctrl.law = 4's schedule goes with its trajectory
    dropped = {"resources/default_crossing.lqr.csv"}  # the shipped one is not this trajectory's
    if gains.is_file():
        added["resources/default_crossing.lqr.csv"] = gains
    out = into / fmu.name
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename not in added and info.filename not in dropped:  # a trajectory named as a shipped one replaces it
                dst.writestr(info, src.read(info.filename))
        for name, path in added.items():
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            dst.writestr(info, path.read_bytes())
    return out


def build_robot_ssp(out: str | Path, params: object = None, trajectory: str | Path | None = None,
                    allow_other_robot: bool = False, overrides: dict[str, object] | None = None) -> Path:
    """A self-contained .ssp of a robot (a set name, a TOML, a ParameterSet: ssp.scenario.for_robot's rules) and
    a trajectory: both FMUs, the set's values in each component's SSV, the trajectory packed in the controller
    FMU's resources/ as its default one, the default experiment the trajectory's duration + settling. The
    robot is checked against the trajectory's sidecar first; nothing is written when it is refused. overrides:
    parameter values on top of the set's (e.g. {"ctrl.law": 3}), each in the components that have it."""
    from fivebar.ssp.scenario import for_robot
    sc = for_robot(params, trajectory, allow_other_robot)
    meta = sc.meta
    csv = Path(sc.trajectory).resolve()
    scenario_values = {"init.x": float(meta["start"][0]), "init.y": float(meta["start"][1]),
                       "init.working_mode1": int(meta["working_modes"][0]),
                       "init.working_mode2": int(meta["working_modes"][1])}
    values = system_parameters(sc.robot, {**scenario_values, **dict(overrides or {})})
    holder = _Holder()
    work = tempdirs.owned_dir(holder, "ssp-build")
    try:
        ctrl = _controller_with_trajectory(system.fmu_path(system.CONTROLLER), csv, work)
        return build_ssp(out, controller_fmu=ctrl, values=values, stop_time=sc.t_end, step=sc.step)
    finally:
        shutil.rmtree(work, ignore_errors=True)


class _Holder:
    """The owner of a temporary folder (controller.tempdirs) for as long as a caller keeps it."""


def ssp_robot(path: str | Path) -> tuple[object, Path | None]:
    """What an .ssp runs: its robot (a ParameterSet of the plant's SSV model values, encoder and solver settings
    and the controller's gains, its path the .ssp) and its trajectory (the CSV and sidecar packed in the
    controller FMU's resources/, extracted to a folder that lives as long as the robot object; None when the
    .ssp names a trajectory without its sidecar)."""
    from fivebar.plant import params as parameters
    spec = read_ssp(path)
    try:
        plant, ctrl = spec.parameters.get(system.PLANT, {}), spec.parameters.get(system.CONTROLLER, {})
        model = parameters.FiveBarParams.from_dict({k: v for k, v in plant.items() if k in parameters.MODEL_KEYS},
                                                   Path(path).stem, where=f"{path} {ssv_name(system.PLANT)}")
        robot = parameters.ParameterSet(model, {k: v for k, v in plant.items() if k.startswith("encoder.")},
                                        {k: v for k, v in ctrl.items() if k.startswith("ctrl.")},
                                        {k: v for k, v in plant.items() if k.startswith("solver.")},
                                        Path(path).resolve())
        ref = str(ctrl.get("ref.file", "")) or "default_crossing.csv"
        if Path(ref).is_absolute():
            traj = Path(ref) if Path(ref).with_suffix(".json").is_file() else None
        else:
            traj = None
            names = {f"resources/{ref}", f"resources/{Path(ref).with_suffix('.json')}"}
            with zipfile.ZipFile(spec.fmus[system.CONTROLLER]) as zf:
                if names <= set(zf.namelist()):
                    where = tempdirs.owned_dir(robot, "ssp-trajectory")
                    gains = f"resources/{lqr.schedule_path(ref).name}"
                    for n in names | ({gains} & set(zf.namelist())):
                        (where / Path(n).name).write_bytes(zf.read(n))
                    traj = where / Path(ref).name
        return robot, traj
    finally:
        shutil.rmtree(spec.tmpdir, ignore_errors=True)
