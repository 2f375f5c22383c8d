"""Solidification module (SM): grains, pyramids, micro-segregation, liquid channels.

``solidify(case)`` is the stage the workflow runs; it returns a :class:`Microstructure` that every
other module reads (the flow network, the mechanics scene, the failure rule). It touches no solver.
:mod:`.cooling` continues its solidification path in time during a test (effects.solidification).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from adapters.network import Network

from .channels import Channels, build_network, channel_widths
from .microsegregation import Alloy, SolidificationTable, SolidState, build_table, state_at_solid_fraction
from .tessellation import Pyramids, Tessellation, pyramids, random_nuclei, tessellate


@dataclass
class Microstructure:
    tess: Tessellation
    pyr: Pyramids
    solid: SolidState
    channels: Channels
    network: Network
    wall_s: float
    table: SolidificationTable | None = None   # f_s(T, H) of the path, for cooling during a test (cooling.py)

    def summary(self) -> dict:
        h = self.channels.half_width
        return {
            "n_grains": int(self.tess.n_grains),
            "n_channels": int(len(h)),
            "n_network_nodes": int(self.network.n_nodes),
            "n_network_triangles": int(len(self.network.triangles)),
            "gs": float(self.solid.gs),
            "temperature_K": float(self.solid.temperature_K),
            "eutectic_plateau": bool(self.solid.eutectic),
            "mean_h_m": float(h.mean()),
            "min_h_m": float(h.min()),
            "max_h_m": float(h.max()),
            "Ss_per_m": float(self.channels.Ss),
            "sm_wall_s": float(self.wall_s),
        }


def alloy_of(material: dict) -> Alloy:
    return Alloy(material["C0"], material["k"], material["m_l"], material["T_m"], material["T_eut"],
                 material["C_eut"])


def channel_network(tess: Tessellation, channel_facets, mesh_size: float) -> Network:
    """The triangulated channel network: the centroid fan (mesh_size = 0) or gmsh at mesh_size * mean
    sqrt(facet area) (``flow.mesh_size``, :mod:`.gmsh_mesh`)."""
    if mesh_size == 0:
        return build_network(tess, channel_facets)
    from .gmsh_mesh import build_refined_network
    return build_refined_network(tess, channel_facets, mesh_size)


def solidify(case) -> Microstructure:
    t0 = time.perf_counter()
    geo, mat, sol = case["geometry"], case["material"], case["solidification"]
    box = np.asarray(geo["box"], float)
    tess = tessellate(random_nuclei(geo["n_grains"], box, geo["seed"]), box)
    pyr = pyramids(tess)
    alloy = alloy_of(mat)
    table = build_table(alloy, pyr.height, sol["model"], mat["D_s"], sol["cooling_rate"], sol["n_steps"],
                        sol["n_heights"])
    state = state_at_solid_fraction(table, pyr.height, pyr.volume, float(np.prod(box)), sol["target_gs"],
                                    alloy.T_eut)
    ch = channel_widths(tess, pyr, state.pyramid_fs)
    net = channel_network(tess, ch.facet, case["flow"]["mesh_size"])
    return Microstructure(tess, pyr, state, ch, net, time.perf_counter() - t0, table)
