"""Adapters: the only layer that talks to solver processes and couples them (no module here imports workflow).

- ``adapters.network``    the channel network every module reads, the box faces, the medit writer
- ``adapters.flow``       flow-solver interface; FreeFEM (persistent process) and scipy implementations; the
                          flow participant of the coupling
- ``adapters.mechanics``  mechanics interface; YADE (persistent process), bonded and reference models
- ``adapters.coupling``   the partitioned increment loop, its acceleration, the monolithic scheme
- ``adapters.failure``    the capillary failure rule
- ``adapters.process``    start/stop of solver subprocesses, watchdog, cleanup on exit; ``adapters.wire`` the framing
"""
