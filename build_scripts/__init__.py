"""Build the FMUs (CMake), package .fmu archives, build and validate the .ssp."""
