"""AddressSanitizer + UndefinedBehaviorSanitizer (+ LeakSanitizer): a harness (tests/c/fuzz_fmi.c) drives every
FMI 2 and FMI 3 function with valid and invalid calls in random sequences, then 1,000 instantiate/free cycles;
no report, no leak. Both FMUs: the plant, and the controller (-DFUZZ_CONTROLLER: it reads the default trajectory
at every initialization, so the table's allocation and release are checked too)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from fivebar.build_scripts import generate as gen
from fivebar.build_scripts.build import FMU_SRC, fmi_include_dir
from fivebar.build_scripts.variables import FMUS

HERE = Path(__file__).resolve().parent
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=undefined", "-fno-omit-frame-pointer", "-g", "-O1"]
ENV = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=23",
       "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1:exitcode=24"}


def _cc() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if not cc:
        pytest.skip("no C compiler on PATH")
    return cc


def _compile(cc: str, sources: list[Path], out: Path, gen_dir: Path | None = None,
             defines: tuple[str, ...] = ()) -> None:
    inc = ["-I", str(FMU_SRC), "-isystem", str(fmi_include_dir())]
    if gen_dir is not None:
        inc += ["-I", str(gen_dir)]
    cmd = [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", *SAN, *defines, *inc, *map(str, sources), "-lm", "-o",
           str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    missing_runtime = "cannot find" in res.stderr and any(k in res.stderr for k in ("asan", "ubsan", "sanitize"))
    if res.returncode != 0 and missing_runtime:
        pytest.skip(f"the sanitizer runtimes are not installed: {res.stderr.strip()[:200]}")
    assert res.returncode == 0, res.stderr


@pytest.fixture(scope="module", params=["FiveBarPlant", "FiveBarController", "FiveBarController-lqr"])
def harness(fmu_build, tmp_path_factory, request) -> list[str]:
    """The harness binary of one FMU and its extra arguments (-lqr: ctrl.law = 4, its gain schedule read too)."""
    cc = _cc()
    model, _, law = request.param.partition("-")
    gen_dir = fmu_build.build_dir / "gen" / model
    spec = FMUS[model]
    srcs = [HERE / "c" / "fuzz_fmi.c", *(FMU_SRC / s for s in [*gen.FMI_SOURCES[2], *gen.FMI_SOURCES[3]])]
    srcs += [FMU_SRC / s for s in [*gen.COMMON_SOURCES, spec.model_source, *spec.extra_sources]]
    srcs += [gen_dir / s for s in gen.GENERATED_SOURCES]
    out = tmp_path_factory.mktemp("asan") / f"fuzz_{model}"
    controller = model == "FiveBarController"
    _compile(cc, srcs, out, gen_dir, ("-DFUZZ_CONTROLLER",) if controller else ())
    extra = []
    if controller:  # a short table at the default start (the shipped 8601 rows would make 2000 reads slow)
        csv = out.parent / "short.csv"
        csv.write_text("t,x,y,vx,vy,ax,ay\n" + "".join(f"{k * 5e-4:g},0.05,0.125,0,0,0,0\n" for k in range(21)))
        extra = [str(csv)]
        if law == "lqr":
            from fivebar.controller import lqr
            rows = "".join(f"{k * 5e-4:g},-800,-570,-0.5,-0.7,-580,780,-0.7,1.3\n" for k in range(21))
            lqr.schedule_path(csv).write_text(
                f"# fivebar-lqr 1 robot=dextar_like trajectory={csv.name} fnv1a64={lqr.fnv1a64(csv.read_bytes()):016x} "
                f"rows=21 dt=0.0005 q_pos=1e8 q_vel=1e4 r_tau=100\n{lqr.HEADER}\n{rows}")
            extra.append("4")
    return [str(out), *extra]


def test_leak_sanitizer_is_active(tmp_path):
    """Guard: the leak check below would pass vacuously if LeakSanitizer were not running."""
    src = tmp_path / "leak.c"
    src.write_text("#include <stdlib.h>\nvoid *volatile keep;\nint main(void) { keep = malloc(64); keep = 0; "
                   "return 0; }\n")
    _compile(_cc(), [src], tmp_path / "leak")
    res = subprocess.run([str(tmp_path / "leak")], capture_output=True, text=True, env=ENV)
    if "LeakSanitizer does not work" in res.stderr or "ptrace" in res.stderr:
        pytest.skip(f"LeakSanitizer cannot run here: {res.stderr.strip()[:200]}")
    assert res.returncode == 23 and "detected memory leaks" in res.stderr


@pytest.mark.parametrize("seed", [1, 2])
def test_random_fmi_call_sequences_and_1000_instantiate_free_cycles_are_clean(harness, seed):
    res = subprocess.run([harness[0], "12000", "1000", str(seed), *harness[1:]], capture_output=True, text=True,
                         env=ENV, timeout=300)
    assert res.returncode == 0, res.stderr[-4000:]
    assert "Sanitizer" not in res.stderr and "runtime error" not in res.stderr, res.stderr[-4000:]
    m = re.search(r"calls=(\d+) cycles=(\d+) messages=(\d+) steps_ok=(\d+) restores_ok=(\d+)", res.stdout)
    assert m, res.stdout
    calls, cycles, messages, steps_ok, restores_ok = map(int, m.groups())
    assert calls - 18 * cycles >= 10000  # random calls, beyond the cycles
    assert cycles == 1000
    # the random walk reached step mode and state restores, and the invalid calls were reported
    assert steps_ok > 1000 and restores_ok > 10 and messages > 1000
