"""The CAN gateway: run the controller FMU against real drives (CiA 402 CST, ODrive CAN Simple) or simulated
drives on python-can's virtual bus, in lock-step (simulation) or in real time (bench).

Modules, one concept each:
``config`` (TOML configuration), ``cia402`` and ``odrive`` (wire codecs, no I/O), ``bus`` (the recorded,
fault-injectable bus wrapper), ``drives`` (the master side of both protocols behind one interface),
``sim_drives`` (simulated drives that answer as the real protocols do), ``backends`` (plant and controller
adapters chosen by name), ``supervisor`` (safety), ``clock`` (lock-step and real-time), ``recorder`` (cycle
CSV + frame log), ``loop`` (the cycle), ``cli`` (``fivebar hil``), ``resolution`` (the payload-resolution
bound), ``bench`` (numbers for ``fivebar bench``). See README.md.
"""
