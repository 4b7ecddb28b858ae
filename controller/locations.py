"""Where the built FMUs, the .ssp and the C libraries are read from and where `fivebar build` writes them:
decided here only.

Two ways fivebar runs:
- from a source checkout (the editable install of ``make demo`` / ``make test``): ``fmu_src/`` sits beside
  the packages and everything is built, incrementally, into ``build/`` at the checkout's root;
- installed from a wheel (or from the sdist, which pip turns into a wheel): the wheel build compiled the
  FMUs and put them, the .ssp and the C libraries under ``build_scripts/artifacts/`` in the same layout as
  ``build/`` (``fmu/``, ``fmu/fmi3/``, ``ssp/``, ``lib/``). They are only read at run time; nothing is
  compiled and nothing is written into site-packages. Results go to the current folder (each command's
  ``--out``), unpacked FMUs to ``controller.tempdirs``' folders (a RAM disk or the system's temporary folder), removed
  when their engine closes; a checkout's C engine keeps them in build/cache/ (``cache_dir``).

Standard library only; in controller/, the lowest layer that needs it (the gateway finds its C library here).
"""

from __future__ import annotations

from pathlib import Path

# the folder that holds plant/, controller/, ssp/ and build_scripts/: a checkout's root, or site-packages
ROOT = Path(__file__).resolve().parent.parent
FMU_SRC = ROOT / "fmu_src"
CHECKOUT_BUILD = ROOT / "build"
# filled by the wheel build (setup.py); absent from a checkout
SHIPPED = ROOT / "build_scripts" / "artifacts"


def source_checkout() -> bool:
    """Whether the C sources are beside the packages (a checkout or an unpacked sdist), so FMUs can be built."""
    return (FMU_SRC / "CMakeLists.txt").is_file()


def artifacts_dir() -> Path:
    """The folder with fmu/, fmu/fmi3/, ssp/ and lib/ that commands read: build/ of a checkout, else the
    wheel's shipped artifacts."""
    return CHECKOUT_BUILD if source_checkout() else SHIPPED


class NoSources(FileNotFoundError):
    """An installed fivebar asked to compile or to rewrite its own files: it carries no C sources, and
    site-packages is not written."""


def cache_dir() -> Path | None:
    """Where the C engine keeps FMUs unpacked between commands (ssp.cengine_cache): build/cache/ of a checkout
    (it goes with `make clean`); None for an installed fivebar (site-packages is not written: each engine unpacks
    into a folder of its own, removed when it closes)."""
    return CHECKOUT_BUILD / "cache" if source_checkout() else None


def require_sources(what: str = "fivebar build compiles fmu_src/") -> None:
    """Raise NoSources, with what to do, outside a source checkout; `what` says what needed one."""
    if not source_checkout():
        raise NoSources(f"{what} of a source checkout (or of the sdist); this installed fivebar has none: it "
                        f"ships its FMUs prebuilt in {SHIPPED} and writes nothing into {ROOT}")


__all__ = ["ROOT", "FMU_SRC", "CHECKOUT_BUILD", "SHIPPED", "source_checkout", "artifacts_dir", "cache_dir",
           "require_sources", "NoSources"]
