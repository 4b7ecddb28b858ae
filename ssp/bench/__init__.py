"""`fivebar bench`: what one step, one run and one campaign cost, our FMUs side by side with what a user would
pick instead. One module per section (``ssp.bench.<section>``), the shared pieces beside them (``table``:
statistics and the table; ``reference``: the run the steppers replay; ``steppers``: the raw FMU steppers;
``tools``: the tool runners), and ``command``: SECTIONS, the command's options and its run.
"""

from fivebar.ssp.bench.command import SECTIONS, add_arguments, run

__all__ = ["SECTIONS", "add_arguments", "run"]
