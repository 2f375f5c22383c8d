"""Hot-tearing granular model: the workflow that runs a case through its stages.

Layout (what each part may touch):
- ``workflow.config``          case files: defaults + overlay + validation (touches nothing else)
- ``workflow.solidification``  SM: Voronoi grains, pyramids, 1D micro-segregation, channel widths
- ``workflow.scenes``          what a scene kind does with the SM output, through ``adapters``
- ``workflow.output``          files a person or ParaView opens
- ``adapters``                 the only code that talks to solver processes (FreeFEM, YADE)
"""
__version__ = "0.1.0"
