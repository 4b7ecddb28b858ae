"""The version of fivebar-fmi: the one place it is written.

pyproject.toml reads it (``[tool.setuptools.dynamic]``, so the package metadata carries it), the FMUs'
modelDescription (``version``, ``generationTool``) and the .ssp (``fileversion``, ``generationTool``) are
generated with it, and ``fivebar --version`` prints it. A module rather than ``importlib.metadata`` because the
wheel build generates the FMUs before the package is installed, and a checkout need not be reinstalled to
see a new number. Standard library only: ``fivebar --version`` imports nothing else.
"""

VERSION = "0.1.0"
GENERATION_TOOL = f"fivebar-fmi {VERSION}"

__all__ = ["VERSION", "GENERATION_TOOL"]
