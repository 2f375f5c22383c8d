"""Adapters: the only layer that talks to solver processes and couples them.

- ``adapters.flow``       flow-solver interface; FreeFEM (persistent process) and scipy implementations
- ``adapters.process``    start/stop of solver subprocesses, binary framing, cleanup on exit
"""
