"""The CAN gateway: run the controller FMU against real drives (CiA 402 CST, ODrive CAN Simple) or simulated
drives on python-can's virtual bus, in lock-step (simulation) or in real time (bench).

Modules, one concept each:
``config`` (TOML configuration), ``cia402`` and ``odrive`` (wire codecs, no I/O), ``bus`` (the recorded,
fault-injectable bus wrapper), ``drives`` (the master side of both protocols behind one interface),
``injection`` (the fault-injection vocabulary), ``sim_cia402`` and ``sim_odrive`` (simulated drives that answer as
the real protocols do), ``sim_drives`` (the simulated world: plant and drives), ``backends`` (plant and controller
adapters chosen by name), ``faults`` (the faults and their words), ``supervisor`` (the fault latch between runs),
``clock`` (real time and simulated time), ``recorder`` (cycle CSV + frame log), ``loop`` (configuration, start-up,
the C cycle's run, safe stop), ``summary`` (a run's summary and verdict), ``ccycle`` (the one cycle, in C, on
every clock; its library mirror ``ccycle_lib`` and records ``ccycle_records``), ``cli`` (``fivebar hil``),
``resolution`` (the payload-resolution bound), ``bench`` (numbers for ``fivebar bench``). See README.md.
"""
