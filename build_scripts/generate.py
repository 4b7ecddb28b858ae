"""Generate, from the one variable table (``variables.py``), everything that must agree with it:
``modelDescription.xml`` (FMI 2.0 and 3.0), ``buildDescription.xml`` (FMI 3.0), the C header and table of
value references and start values (``model_variables.h/.c``) and ``documentation/index.html``.
"""

from __future__ import annotations

import html
from pathlib import Path

from fivebar.build_scripts.variables import FMUS, UNITS, FmuSpec, Var
from fivebar.plant.params import ParameterSet, load

from fivebar.build_scripts.version import GENERATION_TOOL, VERSION  # noqa: F401 (the modelDescription's; one version)
LOG_CATEGORIES = [
    ("logEvents", "initialization, termination, instance life cycle"),
    ("logStatusWarning", "calls that returned a warning"),
    ("logStatusDiscard", "calls that returned discard (always reported)"),
    ("logStatusError", "calls that returned an error (always reported)"),
    ("logStatusFatal", "calls that returned fatal (always reported)"),
    ("logAll", "every call, with the state it was made in"),
]

# C sources of every FMU, relative to fmu_src/ (and to sources/ in the .fmu); the model file is added.
COMMON_SOURCES = ["fmi/instance.c", "fmi/fmu_state.c", "core/fivebar_kinematics.c", "core/fivebar_dynamics.c", "core/fivebar_zmodel.c"]
HEADERS = ["fmi/instance.h", "fmi/model.h", "fmi/variable.h", "fmi/fmi3_entry.h", "core/fivebar.h", "core/fivebar_inline.h", "core/fivebar_model_params.h"]
# the entry points of each FMI version (FMI 3 keeps the functions a co-simulation FMU does not provide apart)
FMI_SOURCES = {2: ["fmi/fmi2.c"], 3: ["fmi/fmi3.c", "fmi/fmi3_not_provided.c"]}
GENERATED_SOURCES = ["model_variables.c"]
GENERATED_HEADERS = ["model_variables.h"]


def sources(spec: FmuSpec, fmi_version: int) -> list[str]:
    """The C files to compile for one FMU and FMI version, relative to sources/."""
    return [*FMI_SOURCES[fmi_version], *COMMON_SOURCES, spec.model_source, *spec.extra_sources, *GENERATED_SOURCES]


def _fmt(x: float) -> str:
    return repr(float(x))


def _attr(**kw: object) -> str:
    return "".join(f' {k}="{html.escape(str(v), quote=True)}"' for k, v in kw.items() if v is not None)


def _units_xml(vars_: list[Var], indent: str) -> str:
    used = sorted({v.unit for v in vars_ if v.unit})
    lines = [f"{indent}<UnitDefinitions>"]
    for u in used:
        lines.append(f'{indent}  <Unit name="{u}"><BaseUnit{_attr(**UNITS[u])}/></Unit>')
    lines.append(f"{indent}</UnitDefinitions>")
    return "\n".join(lines)


def _log_categories_xml(indent: str) -> str:
    lines = [f"{indent}<LogCategories>"]
    lines += [f'{indent}  <Category{_attr(name=n, description=d)}/>' for n, d in LOG_CATEGORIES]
    lines.append(f"{indent}</LogCategories>")
    return "\n".join(lines)


def _start(v: Var) -> str | None:
    if v.start is None:
        return None
    if v.type == "Float64":
        return _fmt(v.start)
    if v.type == "Boolean":
        return "true" if v.start else "false"
    if v.type == "String":
        return str(v.start)
    return str(int(v.start))


def _range(v: Var) -> dict[str, str | None]:
    if v.type == "Float64":
        return {"min": None if v.min is None else _fmt(v.min), "max": None if v.max is None else _fmt(v.max)}
    if v.type == "Int32":
        return {"min": None if v.min is None else str(int(v.min)), "max": None if v.max is None else str(int(v.max))}
    return {}


def initial_dependencies(v: Var, vars_: list[Var]) -> list[Var]:
    """The knowns an output's initial value depends on, as the table says: the inputs it names (``init_inputs``)
    and, unless it is a constant start value (``init_from_parameters``), every parameter (as a group: they set the
    initial state and the reference, and are never connected, so they cannot close a loop). An output with no
    input there breaks what would otherwise be an algebraic loop at initialization."""
    return [k for k in vars_ if (k.causality == "parameter" and v.init_from_parameters) or k.name in v.init_inputs]


def _deps(v: Var, vars_: list[Var], index: dict[str, int] | None = None) -> str:
    """The dependencies attribute: FMI 2 model-variable indices, FMI 3 value references, ascending."""
    keys = sorted(index[k.name] if index else k.vr for k in initial_dependencies(v, vars_))
    return " ".join(map(str, keys))


def model_description_fmi2(spec: FmuSpec, pset: ParameterSet) -> str:
    vars_ = spec.variables(pset)
    de = spec.default_experiment
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           "<fmiModelDescription" + _attr(fmiVersion="2.0", modelName=spec.model_identifier,
                                          guid=spec.token(pset), description=spec.description,
                                          generationTool=GENERATION_TOOL, version=VERSION,
                                          variableNamingConvention="structured", numberOfEventIndicators=0) + ">",
           "  <CoSimulation" + _attr(modelIdentifier=spec.model_identifier,
                                     canHandleVariableCommunicationStepSize="true",
                                     canInterpolateInputs="false", maxOutputDerivativeOrder=0,
                                     canRunAsynchronuously="false", canBeInstantiatedOnlyOncePerProcess="false",
                                     canNotUseMemoryManagementFunctions="false", canGetAndSetFMUstate="true",
                                     canSerializeFMUstate="true", providesDirectionalDerivative="false") + ">",
           "    <SourceFiles>"]
    out += [f'      <File name="{s}"/>' for s in sources(spec, 2)]
    out += ["    </SourceFiles>", "  </CoSimulation>", _units_xml(vars_, "  "), _log_categories_xml("  "),
            "  <DefaultExperiment" + _attr(startTime=_fmt(de["startTime"]), stopTime=_fmt(de["stopTime"]),
                                           stepSize=_fmt(de["stepSize"])) + "/>",
            "  <ModelVariables>"]
    type2 = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}
    # FMI 2 needs no independent variable, and FMI Library (libcosim, OMSimulator) rejects one without a start
    # value: `time` is declared in FMI 3 only (its value reference stays reserved).
    vars_ = [v for v in vars_ if v.causality != "independent"]
    index = {v.name: i + 1 for i, v in enumerate(vars_)}
    for v in vars_:
        out.append(f"    <!-- index {index[v.name]} -->")
        out.append("    <ScalarVariable" + _attr(name=v.name, valueReference=v.vr, description=v.description,
                                                  causality=v.causality, variability=v.variability) + ">")
        out.append(f"      <{type2[v.type]}" + _attr(unit=v.unit if v.type == "Float64" else None,
                                                     start=_start(v), **_range(v)) + "/>")
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    outputs = [v for v in vars_ if v.causality == "output"]
    out += ["  <ModelStructure>", "    <Outputs>"]
    out += [f'      <Unknown index="{index[v.name]}" dependencies=""/>' for v in outputs]
    out += ["    </Outputs>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{index[v.name]}" dependencies="{_deps(v, vars_, index)}"/>' for v in outputs]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def model_description_fmi3(spec: FmuSpec, pset: ParameterSet) -> str:
    vars_ = spec.variables(pset)
    de = spec.default_experiment
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           "<fmiModelDescription" + _attr(fmiVersion="3.0", modelName=spec.model_identifier,
                                          instantiationToken=spec.token(pset), description=spec.description,
                                          generationTool=GENERATION_TOOL, version=VERSION,
                                          variableNamingConvention="structured") + ">",
           "  <CoSimulation" + _attr(modelIdentifier=spec.model_identifier, canGetAndSetFMUState="true",
                                     canSerializeFMUState="true", providesDirectionalDerivatives="false",
                                     providesAdjointDerivatives="false", providesPerElementDependencies="false",
                                     canHandleVariableCommunicationStepSize="true", maxOutputDerivativeOrder=0,
                                     providesIntermediateUpdate="false", mightReturnEarlyFromDoStep="false",
                                     canReturnEarlyAfterIntermediateUpdate="false", hasEventMode="false",
                                     providesEvaluateDiscreteStates="false") + "/>",
           _units_xml(vars_, "  "), _log_categories_xml("  "),
           "  <DefaultExperiment" + _attr(startTime=_fmt(de["startTime"]), stopTime=_fmt(de["stopTime"]),
                                          stepSize=_fmt(de["stepSize"])) + "/>",
           "  <ModelVariables>"]
    for v in vars_:
        if v.type == "String":  # FMI 3: a String's start value is a <Start value=".."/> child element
            out.append("    <String" + _attr(name=v.name, valueReference=v.vr, description=v.description,
                                             causality=v.causality, variability=v.variability) + ">")
            if v.start is not None:
                out.append("      <Start" + _attr(value=_start(v)) + "/>")
            out.append("    </String>")
            continue
        out.append(f"    <{v.type}" + _attr(name=v.name, valueReference=v.vr, description=v.description,
                                            causality=v.causality, variability=v.variability,
                                            unit=v.unit if v.type == "Float64" else None,
                                            start=_start(v), **_range(v)) + "/>")
    out.append("  </ModelVariables>")
    outputs = [v for v in vars_ if v.causality == "output"]
    out += ["  <ModelStructure>"]
    out += [f'    <Output valueReference="{v.vr}" dependencies=""/>' for v in outputs]
    out += [f'    <InitialUnknown valueReference="{v.vr}" dependencies="{_deps(v, vars_)}"/>' for v in outputs]
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def build_description_fmi3(spec: FmuSpec) -> str:
    out = ['<?xml version="1.0" encoding="UTF-8"?>', '<fmiBuildDescription fmiVersion="3.0">',
           f'  <BuildConfiguration modelIdentifier="{spec.model_identifier}">',
           '    <SourceFileSet language="C99">']
    out += [f'      <SourceFile name="{s}"/>' for s in sources(spec, 3)]
    out += ["    </SourceFileSet>", "  </BuildConfiguration>", "</fmiBuildDescription>", ""]
    return "\n".join(out)


_C_TYPE = {"Float64": "FMU_FLOAT64", "Int32": "FMU_INT32", "Boolean": "FMU_BOOLEAN", "String": "FMU_STRING"}
_C_CAUS = {"parameter": "FMU_PARAMETER", "calculatedParameter": "FMU_CALCULATED_PARAMETER", "input": "FMU_INPUT",
           "output": "FMU_OUTPUT", "local": "FMU_LOCAL", "independent": "FMU_INDEPENDENT"}
_C_VAR = {"constant": "FMU_CONSTANT", "fixed": "FMU_FIXED", "tunable": "FMU_TUNABLE", "discrete": "FMU_DISCRETE",
          "continuous": "FMU_CONTINUOUS"}
_C_PREFIX = {"Float64": "F64", "Int32": "I32", "Boolean": "BOOL", "String": "STR"}


def _indices(vars_: list[Var]) -> dict[str, int]:
    count: dict[str, int] = {}
    out = {}
    for v in vars_:
        out[v.name] = count.get(v.type, 0)
        count[v.type] = out[v.name] + 1
    return out


def c_header(spec: FmuSpec, pset: ParameterSet) -> str:
    vars_ = spec.variables(pset)
    idx = _indices(vars_)
    n = {t: sum(v.type == t for v in vars_) for t in _C_TYPE}
    lines = ["/* model_variables.h - GENERATED by build_scripts/generate.py from build_scripts/variables.py.",
             " * Do not edit: change the table and rebuild. */",
             "#ifndef MODEL_VARIABLES_H", "#define MODEL_VARIABLES_H", "", '#include "fmi/variable.h"', "",
             f'#define MODEL_IDENTIFIER "{spec.model_identifier}"',
             f'#define MODEL_INSTANTIATION_TOKEN "{spec.token(pset)}"',
             f"#define MODEL_N_VARIABLES {len(vars_)}"]
    lines += [f"#define MODEL_N_{t.upper()} {n[t]}" for t in _C_TYPE]
    lines += ["", "/* value references */", "enum {"]
    lines += [f"    VR_{v.c_name} = {v.vr}," for v in vars_]
    lines += ["    VR_END_", "};", ""]
    for t in _C_TYPE:
        members = [v for v in vars_ if v.type == t]
        if not members:
            continue
        lines += [f"/* index of each {t} variable in the model's {t} values */", "enum {"]
        lines += [f"    {_C_PREFIX[t]}_{v.c_name} = {idx[v.name]}," for v in members]
        lines += [f"    {_C_PREFIX[t]}_END_", "};", ""]
    lines += ["/* the table, sorted by value reference (MODEL_VARIABLES[vr].vr == vr) */",
              "extern const FmuVariable MODEL_VARIABLES[MODEL_N_VARIABLES];", "", "#endif", ""]
    return "\n".join(lines)


def _c_string(text: str) -> str:
    """A C string literal (ASCII; anything else escaped in octal)."""
    out = []
    for ch in text.encode("utf-8"):
        c = chr(ch)
        out.append(c if 32 <= ch < 127 and c not in '"\\?' else f"\\{ch:03o}")
    return '"' + "".join(out) + '"'


def c_table(spec: FmuSpec, pset: ParameterSet) -> str:
    vars_ = spec.variables(pset)
    idx = _indices(vars_)
    lines = ["/* model_variables.c - GENERATED by build_scripts/generate.py from build_scripts/variables.py. */",
             '#include "model_variables.h"', "", "const FmuVariable MODEL_VARIABLES[MODEL_N_VARIABLES] = {"]
    for v in vars_:
        f64 = _fmt(v.start) if (v.type == "Float64" and v.start is not None) else "0.0"
        i32 = str(int(v.start)) if (v.type in ("Int32", "Boolean") and v.start is not None) else "0"
        flags = []
        if v.min is not None:
            flags.append("FMU_HAS_MIN")
        if v.max is not None:
            flags.append("FMU_HAS_MAX")
        if v.min_exclusive:
            flags.append("FMU_MIN_EXCLUSIVE")
        if v.accept_nonfinite:
            flags.append("FMU_ACCEPT_NONFINITE")
        rng = " | ".join(flags) or "0u"
        sstart = "NULL" if v.type != "String" or v.start is None else _c_string(str(v.start))
        lines.append(f'    {{{v.vr}u, {_C_TYPE[v.type]}, {_C_CAUS[v.causality]}, {_C_VAR[v.variability]}, '
                     f'{idx[v.name]}u, "{v.name}", {f64}, {i32}, {rng}, '
                     f'{_fmt(v.min if v.min is not None else 0.0)}, {_fmt(v.max if v.max is not None else 0.0)}, '
                     f'{sstart}}},')
    lines += ["};", ""]
    return "\n".join(lines)


def documentation(spec: FmuSpec, pset: ParameterSet) -> str:
    vars_ = spec.variables(pset)
    rows = []
    for v in vars_:
        rng = ""
        if v.min is not None:
            rng += (">" if v.min_exclusive else ">=") + f" {v.min:g}"
        if v.max is not None:
            rng += f" <= {v.max:g}"
        start = "" if v.start is None else html.escape(_start(v) or "")
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in (
            v.vr, f"<code>{html.escape(v.name)}</code>", v.type, v.causality, v.variability,
            html.escape(v.unit or ""), start, html.escape(rng), html.escape(v.description))) + "</tr>")
    de = spec.default_experiment
    model_html = spec.doc_html.format(de=de, log_categories=", ".join(n for n, _ in LOG_CATEGORIES)) \
        if spec.doc_html else f"""<h2>Model</h2>
<p>Full coordinates q = (q11, p1, q21, p2) (absolute angles): base joints A11 = (-d/2, 0), A21 = (d/2, 0);
elbows A_i2 = A_i1 + l_ip u(q_i1); end effector A13 = A_i2 + l_id u(p_i). The index-1 DAE
[M -Phi_q^T; Phi_q 0][q''; mu] = [S tau + tau_f - c; gamma] stays regular at Type 2 singularities (kappa = 0),
so the FMU simulates through them and the assembly mode can change. Each communication step of size H is
split into n = ceil(H / solver.h_max) equal RK4 substeps (any H, not only multiples of h_max), each followed by a
projection of positions and velocities onto the constraint manifold; with solver.tol &gt; 0, Dormand-Prince 5(4)
steps of at most solver.h_max instead, each accepted when its embedded error is within tol (1 + |y|), then
projected (the step size is carried from one communication step to the next). The torques are held over the step.
Friction at the actuated joints: -fv dq - fc tanh(dq / 0.01 rad/s) (smooth: no chatter at zero speed).
Encoders: q_meas = D round(q / D) with D = 2 pi / encoder.counts_per_rev (when &gt; 0), plus Gaussian noise of
standard deviation encoder.noise_std from a generator seeded by <code>seed</code> (per instance; deterministic).</p>
<p>Errors: invalid values (NaN, infinite, out of range), an unreachable or singular initial pose, wrong call
order, a mismatching communication point or a non-positive step return Error and log one sentence that names the
function, the variable and the value. Errors are always reported through the logger; other categories follow
SetDebugLogging. Log categories: {", ".join(n for n, _ in LOG_CATEGORIES)}.</p>
<p>Timing (design section 7): the inputs are sampled at the start of a communication step and held over it;
outputs are the state at communication points (no direct feedthrough). With a Gauss-Seidel master that steps the
controller first, the torque computed at t_k drives the plant over [t_k, t_k+1); a Jacobi master (libcosim,
fmpy.ssp) adds one step of delay. Default experiment: start {de['startTime']:g} s, stop {de['stopTime']:g} s, step {de['stepSize']:g} s.</p>"""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{spec.model_identifier}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}td,th{{border:1px solid #ccc;padding:2px 6px;
font-size:90%}}table{{border-collapse:collapse}}</style></head><body>
<h1>{spec.model_identifier}</h1>
<p>{html.escape(spec.description)}. FMI 2.0 and FMI 3.0 co-simulation, one C99 model source
(fivebar-fmi {VERSION}). Start values of the model parameters: parameter set <code>{html.escape(pset.model.name)}</code>.</p>
{model_html}
<h2>Variables</h2>
<table><tr><th>vr</th><th>name</th><th>type</th><th>causality</th><th>variability</th><th>unit</th><th>start</th>
<th>range</th><th>description</th></tr>
{chr(10).join(rows)}
</table></body></html>
"""


def generate(model_identifier: str, out_dir: Path, pset: ParameterSet | None = None) -> Path:
    """Write every generated file of one FMU under out_dir; returns out_dir."""
    spec = FMUS[model_identifier]
    pset = pset or load()
    files = {
        "model_variables.h": c_header(spec, pset),
        "model_variables.c": c_table(spec, pset),
        "fmi2/modelDescription.xml": model_description_fmi2(spec, pset),
        "fmi3/modelDescription.xml": model_description_fmi3(spec, pset),
        "fmi3/buildDescription.xml": build_description_fmi3(spec),
        "documentation/index.html": documentation(spec, pset),
    }
    for rel, text in files.items():
        path = out_dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        # leave unchanged files untouched so incremental builds stay incremental
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    return out_dir


__all__ = ["generate", "sources", "HEADERS", "COMMON_SOURCES", "FMI_SOURCES", "GENERATED_SOURCES", "GENERATED_HEADERS"]
