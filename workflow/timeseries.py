"""Time series of a tensile run that ParaView and meshio both read: two temporal XDMF collections.

``results/<case>/channels.xdmf`` (the channel mid-surfaces, triangles) and ``grains.xdmf`` (the grain
polyhedra, tetrahedra), each a ``<Grid CollectionType="Temporal">`` whose steps carry
``<Time Value = strain>`` [-]. Steps: the undeformed start (strain 0), every ``output.fields_at_strains``
(the first increment reaching it), the first tear and the end of the test; one step per increment
(an increment that is several of these is written once, its name lists why).

Geometry of a step (lumped rigid grains, motion from the mechanics interface: translation u_g of the
nucleus x_g [m] and rotation R_g about it [-]):
    grain g, point X of its reference polyhedron:      x_g(X) = x_g + u_g + R_g (X - x_g)        [m]
    channel c between grains a and b, node X of facet:  x_c(X) = (x_a(X) + x_b(X)) / 2             [m]
(the mid-surface of the channel: half-way between the two faces of the facet as the grains carry
them), and ``displacement_m`` = x - X at every point. Each grain has its own points (tetrahedra of
one grain share them); each channel has its own nodes, because a node on a triple line belongs to
three or more grain pairs, whose mid-surfaces part as the grains move.

Arrays (units in the name; ids and flags are 32-bit integers):
    channels, point data:  pressure_Pa (the flow's nodal liquid pressure; p_a on the nodes of torn
                           channels and wherever the run has no flow solve: the channel's own pressure),
                           displacement_m (3)
    channels, cell data:   pressure_mean_Pa (the channel mean the failure rule tests), half_width_m,
                           torn (0/1), channel_id, grain_a, grain_b (the two grains of the channel:
                           threshold on either to select a grain's channels), time_s
    grains, point data:    displacement_m (3)
    grains, cell data:     von_mises_Pa (per grain), grain_id, time_s
``time_s`` is the time since the start of the loading [s], constant over the cells of a step (meshio's
time-series reader has no per-step field data).

``run.xdmf`` holds both meshes in one file for ParaView (its "XDMF Reader": two blocks, grains and
channels, per step): a temporal collection of spatial collections over the same HDF5 data.

Files: ``series/mesh.h5`` (connectivity, reference points, the constant ids) and one
``series/step_NNNN.h5`` per step. A step's HDF5 file is written and closed before the XML of the
collections is rewritten to a temporary file and renamed over the old one (atomic on POSIX), so a run
killed at any moment leaves two readable series up to the last step written.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

SERIES_DIR = "series"
CHANNELS = "channels.xdmf"
GRAINS = "grains.xdmf"
RUN = "run.xdmf"


@dataclass
class ChannelMesh:
    """Per-channel copies of the network nodes: node k is network node ``node[k]`` of channel ``channel[k]``."""
    X: np.ndarray           # (n, 3) reference positions [m]
    node: np.ndarray        # (n,) network node
    channel: np.ndarray     # (n,) channel of the node
    triangles: np.ndarray   # (T, 3), in the order of network.triangles
    tri_channel: np.ndarray  # (T,)


@dataclass
class GrainMesh:
    """Per-grain points of the tetrahedra of Fig. 1(b): point k belongs to grain ``grain[k]``."""
    X: np.ndarray           # (n, 3) reference positions [m]
    grain: np.ndarray       # (n,)
    tets: np.ndarray        # (T, 4)
    tet_grain: np.ndarray   # (T,)


def channel_mesh(net) -> ChannelMesh:
    ch = np.repeat(net.tri_channel, 3)
    keys, inv = np.unique(np.column_stack([ch, net.triangles.ravel()]), axis=0, return_inverse=True)
    return ChannelMesh(net.points[keys[:, 1]], keys[:, 1], keys[:, 0], inv.reshape(-1, 3).astype(np.int64),
                       net.tri_channel)


def grain_mesh(tess) -> GrainMesh:
    from .solidification.tessellation import tetrahedra
    pts, tets, gid = tetrahedra(tess)
    keys, inv = np.unique(np.column_stack([np.repeat(gid, 4), tets.ravel()]), axis=0, return_inverse=True)
    return GrainMesh(pts[keys[:, 1]], keys[:, 0], inv.reshape(-1, 4).astype(np.int64), gid)


def rigid_motion(X: np.ndarray, grain: np.ndarray, nuclei: np.ndarray, u: np.ndarray, R: np.ndarray) -> np.ndarray:
    """x = x_g + u_g + R_g (X - x_g) for each point X of grain ``grain`` [m]."""
    c = nuclei[grain]
    return c + u[grain] + np.einsum("nij,nj->ni", R[grain], X - c)


class RunSeries:
    """Writes the two collections step by step (see the module docstring)."""

    def __init__(self, out: Path, ms, p_a: float):
        self.out = Path(out)
        self.dir = self.out / SERIES_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        for old in self.dir.glob("step_*"):          # from an earlier run of this case
            old.unlink()
        self.nuclei = ms.tess.nuclei
        self.pairs = ms.tess.facet_grains[ms.channels.facet]
        self.p_a = p_a
        self.cm = channel_mesh(ms.network)
        self.gm = grain_mesh(ms.tess)
        self.steps: list[dict] = []
        import h5py
        with h5py.File(self.dir / "mesh.h5", "w") as f:
            f["channels/triangles"] = self.cm.triangles.astype(np.int32)
            f["channels/points_m"] = self.cm.X
            f["channels/channel_id"] = self.cm.tri_channel.astype(np.int32)
            f["channels/grain_a"] = self.pairs[self.cm.tri_channel, 0].astype(np.int32)
            f["channels/grain_b"] = self.pairs[self.cm.tri_channel, 1].astype(np.int32)
            f["grains/tetrahedra"] = self.gm.tets.astype(np.int32)
            f["grains/points_m"] = self.gm.X
            f["grains/grain_id"] = self.gm.tet_grain.astype(np.int32)

    def positions(self, u: np.ndarray, R: np.ndarray):
        """Channel nodes and grain points moved by the grains' rigid motions [m]."""
        a, b = self.pairs[self.cm.channel, 0], self.pairs[self.cm.channel, 1]
        xc = 0.5 * (rigid_motion(self.cm.X, a, self.nuclei, u, R) + rigid_motion(self.cm.X, b, self.nuclei, u, R))
        xg = rigid_motion(self.gm.X, self.gm.grain, self.nuclei, u, R)
        return xc, xg

    def write(self, strain: float, time_s: float, label: str, u, R, half_width, p_channel, p_nodal, torn,
              von_mises) -> None:
        """One step: HDF5 first, then the two XML files (atomically)."""
        for s in self.steps:
            if abs(s["strain"] - strain) <= 1e-12:         # the same increment for another reason
                if label not in s["label"]:
                    s["label"] += f", {label}"
                    self._write_xml()
                return
        import h5py
        k = len(self.steps)
        name = f"step_{k:04d}.h5"
        xc, xg = self.positions(np.asarray(u, float), np.asarray(R, float))
        torn = np.asarray(torn, bool)
        tri_ch = self.cm.tri_channel
        if p_nodal is None:       # no flow solve (dry test, suction, start): the channel's own pressure
            p_node = np.asarray(p_channel, float)[self.cm.channel]
        else:
            p_node = np.asarray(p_nodal, float)[self.cm.node]
        p_node = np.where(torn[self.cm.channel], self.p_a, p_node)
        tmp = self.dir / (name + ".part")
        with h5py.File(tmp, "w") as f:
            f["channels/points_m"] = xc
            f["channels/displacement_m"] = xc - self.cm.X
            f["channels/pressure_Pa"] = p_node
            f["channels/pressure_mean_Pa"] = np.asarray(p_channel, float)[tri_ch]
            f["channels/half_width_m"] = np.asarray(half_width, float)[tri_ch]
            f["channels/torn"] = torn[tri_ch].astype(np.int32)
            f["channels/time_s"] = np.full(len(tri_ch), float(time_s))
            f["grains/points_m"] = xg
            f["grains/displacement_m"] = xg - self.gm.X
            f["grains/von_mises_Pa"] = np.asarray(von_mises, float)[self.gm.tet_grain]
            f["grains/time_s"] = np.full(len(self.gm.tet_grain), float(time_s))
        os.replace(tmp, self.dir / name)
        self.steps.append({"strain": float(strain), "time_s": float(time_s), "label": label, "file": name})
        self._write_xml()

    # ---- XML ----------------------------------------------------------------------------------------
    def _write_xml(self) -> None:
        nc, tc = len(self.cm.X), len(self.cm.triangles)
        ng, tg = len(self.gm.X), len(self.gm.tets)
        ch = ("channels", ("Triangle", tc, 3, "channels/triangles"), ("channels/points_m", nc),
              [("pressure_Pa", "Node", nc, 1, None), ("displacement_m", "Node", nc, 3, None),
               ("pressure_mean_Pa", "Cell", tc, 1, None), ("half_width_m", "Cell", tc, 1, None),
               ("torn", "Cell", tc, 1, "Int"), ("channel_id", "Cell", tc, 1, "mesh"),
               ("grain_a", "Cell", tc, 1, "mesh"), ("grain_b", "Cell", tc, 1, "mesh"), ("time_s", "Cell", tc, 1, None)])
        gr = ("grains", ("Tetrahedron", tg, 4, "grains/tetrahedra"), ("grains/points_m", ng),
              [("displacement_m", "Node", ng, 3, None), ("von_mises_Pa", "Cell", tg, 1, None),
               ("grain_id", "Cell", tg, 1, "mesh"), ("time_s", "Cell", tg, 1, None)])
        steps = sorted(self.steps, key=lambda s: s["strain"])
        files = ((CHANNELS, "channels", lambda s: self._uniform(ch, s, 6, time=True)),
                 (GRAINS, "grains", lambda s: self._uniform(gr, s, 6, time=True)),
                 # both meshes in one file for ParaView: per step a spatial collection of the two
                 (RUN, "run", lambda s: [f'      <Grid Name={_name(s)} GridType="Collection" CollectionType="Spatial">',
                                         f'        <Time Value="{s["strain"]!r}"/>',
                                         *self._uniform(gr, s, 8), *self._uniform(ch, s, 8), "      </Grid>"]))
        for fname, group, grid in files:
            lines = ['<?xml version="1.0"?>', '<Xdmf Version="3.0">', "  <Domain>",
                     f'    <Grid Name="{group}" GridType="Collection" CollectionType="Temporal">']
            for st in steps:
                lines += grid(st)
            lines += ["    </Grid>", "  </Domain>", "</Xdmf>", ""]
            tmp = self.out / (fname + ".part")
            tmp.write_text("\n".join(lines))
            os.replace(tmp, self.out / fname)

    def _uniform(self, spec, s, indent: int, time: bool = False) -> list:
        """The XML lines of one mesh at one step."""
        group, (ttype, n_cells, per, tpath), (gpath, n_pts), attrs = spec
        mesh, step, sp = f"{SERIES_DIR}/mesh.h5", f"{SERIES_DIR}/{s['file']}", " " * indent
        name = _name(s) if time else f'"{group}"'
        lines = [f'{sp}<Grid Name={name} GridType="Uniform">']
        if time:
            lines.append(f'{sp}  <Time Value="{s["strain"]!r}"/>')
        lines += [f'{sp}  <Topology TopologyType="{ttype}" NumberOfElements="{n_cells}">',
                  f'{sp}    {_item(mesh, tpath, (n_cells, per), "Int")}',
                  f"{sp}  </Topology>",
                  f'{sp}  <Geometry GeometryType="XYZ">',
                  f'{sp}    {_item(step, gpath, (n_pts, 3), "Float")}',
                  f"{sp}  </Geometry>"]
        for aname, center, n, comp, kind in attrs:
            src, dtype = (mesh, "Int") if kind == "mesh" else (step, kind or "Float")
            atype = "Vector" if comp == 3 else "Scalar"
            dims = (n, 3) if comp == 3 else (n,)
            lines += [f'{sp}  <Attribute Name="{aname}" AttributeType="{atype}" Center="{center}">',
                      f'{sp}    {_item(src, f"{group}/{aname}", dims, dtype)}',
                      f"{sp}  </Attribute>"]
        lines.append(f"{sp}</Grid>")
        return lines


def _name(s: dict) -> str:
    return quoteattr(f"strain {s['strain']:.5f} ({s['label']})")


def _item(file: str, path: str, dims, dtype: str) -> str:
    prec = 4 if dtype == "Int" else 8
    d = " ".join(str(x) for x in dims)
    return f'<DataItem Dimensions="{d}" DataType="{dtype}" Precision="{prec}" Format="HDF">{file}:/{path}</DataItem>'


class TensileSeries:
    """What a tensile run writes into its series, increment by increment.

    Steps: the start; the first increment at or past each ``output.fields_at_strains``; the increment
    before the first tear and the first tear; sigma_max and the propagation state (both written at the
    end, when they are known: the increment halfway in strain between the first tear and sigma_max, of
    those strictly between, :func:`propagation_index`) and the end. The paper's three states of Fig. 7 -
    before the first tear, propagation (the first tear when nothing lies between), sigma_max - are what
    view.py draws.
    """

    def __init__(self, out: Path, ms, mech, loop, case):
        self.mech = mech
        self.series = RunSeries(out, ms, case["material"]["p_a"])
        self.due = sorted(case["output"]["fields_at_strains"])
        self.rate = case["mechanics"]["strain_rate"]
        self.prev = None          # the last increment (written if the next one tears first)
        self.at_max = None        # the increment of the largest stress so far
        self.sigma_max = -np.inf
        self.torn_seen = False
        self.after_tear = []      # the increments from the first tear on (the propagation state is one)
        write_view_script(Path(out) / "view.py")
        N = len(ms.tess.nuclei)
        self.series.write(0.0, 0.0, "start", np.zeros((N, 3)), np.broadcast_to(np.eye(3), (N, 3, 3)),
                          0.5 * np.asarray(loop.width, float), loop.p_channel, loop.p_nodal,
                          np.zeros(len(loop.width), bool), np.zeros(N))

    def snapshot(self, res, von_mises) -> dict:
        st = res.state
        return dict(strain=st.time * self.rate, time_s=st.time, u=self.mech.grain_displacement(st),
                    R=self.mech.grain_rotation(st), half_width=0.5 * np.asarray(st.width, float),
                    p_channel=res.p_channel, p_nodal=res.p_nodal, torn=res.torn, von_mises=von_mises)

    def _write(self, snap: dict, label: str) -> None:
        self.series.write(label=label, **snap)

    def increment(self, res, von_mises, sigma: float) -> None:
        snap = self.snapshot(res, von_mises)
        if res.torn.any() and not self.torn_seen:
            self.torn_seen = True
            if self.prev is not None:
                self._write(self.prev, "before the first tear")
            self._write(snap, "first tear")
        hit = False
        while self.due and snap["strain"] >= self.due[0] - 1e-12:
            self.due.pop(0)
            hit = True
        if hit:
            self._write(snap, "output.fields_at_strains")
        if sigma > self.sigma_max:
            self.sigma_max, self.at_max = sigma, snap
        if self.torn_seen:
            self.after_tear.append(snap)
        self.prev = snap

    def finish(self, res, von_mises) -> None:
        if self.at_max is not None:
            self._write(self.at_max, "sigma_max")
        strains = [s["strain"] for s in self.after_tear]
        if self.at_max is not None and strains:
            k = propagation_index(strains, self.at_max["strain"])
            if k is not None:
                self._write(self.after_tear[k], "propagation")
        self._write(self.snapshot(res, von_mises), "end")


def propagation_index(strains, strain_at_max: float):
    """Of the increments from the first tear on (their ``strains``, the first tear first), the one halfway
    in strain between the first tear and sigma_max, among those strictly between the two; None when none
    lies between (sigma_max at, before or one increment after the first tear)."""
    s = np.asarray(strains, float)
    between = np.nonzero((s > s[0] + 1e-15) & (s < strain_at_max - 1e-15))[0]
    if not len(between):
        return None
    mid = 0.5 * (s[0] + strain_at_max)
    return int(between[np.argmin(np.abs(s[between] - mid))])


def write_view_script(path: Path) -> None:
    """The pvpython script of workflow/pvview.py, into the run folder as view.py."""
    import shutil
    shutil.copyfile(Path(__file__).with_name("pvview.py"), path)
