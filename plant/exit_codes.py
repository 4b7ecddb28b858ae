"""The `fivebar` command's exit statuses, one meaning each (README "Exit statuses"). In the bottom layer
because every layer's errors carry one (``exit_status`` on the exception class; ssp.cli turns it into the
status and one line)."""

OK = 0  # the command did what it was asked (the run crossed, the trajectory passed its checks)
FAILURE = 1  # an unexpected failure: a bug, an FMU call that failed, the machine (one line; --debug: traceback)
BAD_INPUT = 2  # an argument, a file or a parameter value refused before (or by the FMU at) the start
NOT_CROSSED = 3  # the run went, but the robot did not cross as planned (or the plant could not be integrated)
CHECK_FAILED = 4  # fivebar check: the trajectory fails one of its checks
SAFE_STOP = 5  # fivebar hil: a latched fault stopped the drives (zero torque, quick stop)
INTERRUPTED = 130  # Ctrl-C

MEANINGS = {OK: "done", FAILURE: "unexpected failure", BAD_INPUT: "bad input", NOT_CROSSED: "did not cross",
            CHECK_FAILED: "trajectory check failed", SAFE_STOP: "safe stop on a latched fault",
            INTERRUPTED: "interrupted"}
