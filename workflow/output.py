"""Files a person or ParaView opens: HDF5 geometry, XDMF/VTU fields, PNG pictures, summary.json.

Everything is written into ``results/<case>/`` as soon as it exists, so a run that fails later keeps it.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def result_dir(case) -> Path:
    root = Path(case["output"]["directory"])
    if not root.is_absolute():
        root = Path.cwd() / root
    d = root / case.name
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_json(path: Path, data: dict) -> None:
    """Strict JSON (NaN/Infinity become null, listed under ``non_finite``), written atomically."""
    from .rundir import dumps_strict, write_atomic
    write_atomic(path, dumps_strict(data))


def write_geometry_h5(path: Path, ms) -> None:
    import h5py
    t, ch, net = ms.tess, ms.channels, ms.network
    with h5py.File(path, "w") as f:
        f.attrs["box_m"] = t.box
        f.attrs["gs"] = ms.solid.gs
        f.attrs["temperature_K"] = ms.solid.temperature_K
        f.attrs["Ss_per_m"] = ch.Ss
        g = f.create_group("grains")
        g["nuclei_m"] = t.nuclei
        g["volume_m3"] = t.grain_volume
        fa = f.create_group("facets")
        fa["grains"] = t.facet_grains
        fa["area_m2"] = t.facet_area
        fa["normal"] = t.facet_normal
        fa["centroid_m"] = t.facet_centroid
        lens = np.array([len(p) for p in t.facet_polygons])
        fa["polygon_offsets"] = np.concatenate([[0], np.cumsum(lens)])
        fa["polygon_vertices"] = np.concatenate([np.asarray(p) for p in t.facet_polygons])
        f["vertices_m"] = t.vertices
        c = f.create_group("channels")
        c["facet"] = ch.facet
        c["half_width_m"] = ch.half_width
        py = f.create_group("pyramids")
        py["grain"] = ms.pyr.grain
        py["facet"] = ms.pyr.facet
        py["height_m"] = ms.pyr.height
        py["volume_m3"] = ms.pyr.volume
        py["solid_fraction"] = ms.solid.pyramid_fs
        n = f.create_group("network")
        n["points_m"] = net.points
        n["triangles"] = net.triangles
        n["triangle_channel"] = net.tri_channel
        n["boundary_edges"] = net.edges
        n["boundary_edge_label"] = net.edge_label


def write_network_xdmf(path: Path, net, cell_data: dict, point_data: dict | None = None) -> None:
    """The channel network as triangles (XDMF + HDF5), cell data per triangle, point data per node."""
    import meshio
    mesh = meshio.Mesh(net.points, [("triangle", net.triangles)],
                       cell_data={k: [_typed(v)] for k, v in cell_data.items()},
                       point_data={k: _typed(v) for k, v in (point_data or {}).items()})
    meshio.write(path, mesh)


def _typed(v) -> np.ndarray:
    """Ids and flags as 32-bit integers, everything else as float64."""
    v = np.asarray(v)
    return v.astype(np.int32) if v.dtype.kind in "iub" else v.astype(float)


def write_grains_vtu(path: Path, ms) -> None:
    import meshio
    from .solidification.tessellation import tetrahedra
    pts, tets, gid = tetrahedra(ms.tess)
    meshio.write(path, meshio.Mesh(pts, [("tetra", tets)], cell_data={"grain_id": [gid.astype(np.int32)]}))


def plot_network(path: Path, net, box, values, label: str, title: str, max_triangles: int = 60000,
                 cmap: str = "viridis") -> None:
    """3D picture of the channel network coloured by a per-triangle value (all channels, or those cut
    by the three visible faces when there are more than max_triangles)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    values = np.asarray(values, float)
    tri = net.points[net.triangles]
    keep = np.ones(len(tri), dtype=bool)
    note = ""
    if len(tri) > max_triangles:   # draw the channels cut by the three visible faces only
        on = net.node_face[:, [1, 2, 5]].any(axis=1)      # x = Lx, y = 0, z = Lz
        ch = np.unique(net.tri_channel[on[net.triangles].any(axis=1)])
        keep = np.isin(net.tri_channel, ch)
        note = " (channels cut by x = Lx, y = 0, z = Lz)"
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    v = values[keep]
    finite = np.isfinite(v)
    vmin, vmax = (np.nanmin(v[finite]), np.nanmax(v[finite])) if finite.any() else (0, 1)
    norm = colors.Normalize(vmin=vmin, vmax=vmax if vmax > vmin else vmin + 1)
    cm = plt.get_cmap(cmap)
    fc = cm(norm(np.where(finite, v, vmin)))
    coll = Poly3DCollection(tri[keep] * 1e6, facecolors=fc, edgecolors="none", linewidths=0)
    ax.add_collection3d(coll)
    box_axes(ax, box, title + note)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cm)
    fig.colorbar(sm, ax=ax, shrink=0.7, label=label)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def box_axes(ax, box, title: str) -> None:
    """Limits, labels (um) and title of a 3D view of the RVE."""
    ax.set_xlim(0, box[0] * 1e6)
    ax.set_ylim(0, box[1] * 1e6)
    ax.set_zlim(0, box[2] * 1e6)
    ax.set_xlabel("x [um]")
    ax.set_ylabel("y [um]")
    ax.set_zlabel("z [um]")
    ax.set_title(title, fontsize=10)


def finish_plot(fig, ax, path, xlabel: str, ylabel: str, title: str) -> None:
    """Labels, legend, grid, save and close of a 2D figure."""
    import matplotlib.pyplot as plt
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


class RunLog:
    """Start, end, duration and output folder of a run, on stderr and in run.log."""

    def __init__(self, case, outdir: Path):
        self.case = case
        self.outdir = outdir
        self.t0 = time.perf_counter()
        self.path = outdir / "run.log"
        self.say(f"start case {case.name} ({case['scene']['kind']}) -> {outdir}")

    def say(self, text: str) -> None:
        import sys
        line = f"[{time.strftime('%H:%M:%S')}] {text}"
        print(line, file=sys.stderr, flush=True)
        with open(self.path, "a") as fh:
            fh.write(line + "\n")

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0
