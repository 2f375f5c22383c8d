"""The ParaView time series of a tensile run (workflow/timeseries.py): read back with meshio's
time-series reader, geometry against the grains' rigid motions, a killed run, view.py under xvfb, and
the grain rotations of the mechanics solvers against an exact answer."""
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import h5py
import meshio
import numpy as np
import pytest


from ..scenes import MAT, run_in, two_grains

ROOT = Path(__file__).resolve().parents[2]
# in-process solvers (reference mechanics, scipy flow): a 40-grain coupled test to fracture in ~3 s
TINY = ["geometry.n_grains=40", "geometry.box=[3.42e-4,3.42e-4,3.42e-4]", "geometry.seed=4",
        "mechanics.strain_increment=1e-3", "mechanics.max_strain=0.04", "mechanics.solver=reference",
        "flow.solver=scipy", "output.png=false"]
FIELDS = [0.005, 0.01]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    case, summary, out, hist = run_in(tmp_path_factory.mktemp("series"), "gs094",
                                      TINY + [f"output.fields_at_strains=[{FIELDS[0]},{FIELDS[1]}]"])
    with h5py.File(out / "geometry.h5") as f:
        geo = {k: f[k][:] for k in ("network/triangles", "network/triangle_channel", "channels/half_width_m",
                                    "channels/facet", "facets/grains", "facets/polygon_offsets",
                                    "facets/polygon_vertices", "pyramids/grain", "pyramids/facet")}
    return case, summary, hist, geo, out


def read_series(path):
    with meshio.xdmf.TimeSeriesReader(path) as r:
        points, cells = r.read_points_cells()
        steps = [r.read_data(k) for k in range(r.num_steps)]
    return points, cells, steps


def expected_strains(hist, fields):
    """The strains the series must hold, from history.h5 alone: 0, the first increment at or past
    each requested strain, the increment before the first tear, the first tear, sigma_max, the
    propagation state (halfway in strain between the first tear and sigma_max, of the increments
    strictly between), the end."""
    eps, n_torn = hist["strain"], hist["n_torn"]
    peak = int(np.argmax(hist["stress"]))
    out = {0.0, float(eps[peak]), float(eps[-1])}
    out |= {float(eps[np.argmax(eps >= f - 1e-12)]) for f in fields}
    first = int(np.argmax(n_torn > 0))
    out |= {float(eps[first]), float(eps[first - 1])}
    between = [i for i in range(first + 1, peak)]
    if between:
        mid = 0.5 * (eps[first] + eps[peak])
        out.add(float(eps[min(between, key=lambda i: abs(eps[i] - mid))]))
    return sorted(out)


def test_meshio_reads_both_collections_with_the_right_times_arrays_and_counts(run):
    case, s, hist, geo, out = run
    assert s["status"] == "ok" and s["n_torn_channels"] > 0
    want = expected_strains(hist, FIELDS)
    polys = np.split(geo["facets/polygon_vertices"], geo["facets/polygon_offsets"][1:-1])
    # channels: one node per polygon vertex and one for the centroid, per channel; the network's triangles
    n_nodes = sum(len(polys[f]) + 1 for f in geo["channels/facet"])
    points, cells, steps = read_series(out / "channels.xdmf")
    times = [t for t, _, _ in steps]
    assert times == pytest.approx(want, abs=1e-12)
    assert points.shape == (n_nodes, 3)
    assert cells[0].type == "triangle" and len(cells[0].data) == len(geo["network/triangles"])
    rate = case["mechanics"]["strain_rate"]
    for t, pd, cd in steps:
        assert set(pd) == {"pressure_Pa", "displacement_m"}
        assert set(cd) == {"pressure_mean_Pa", "half_width_m", "torn", "channel_id", "grain_a", "grain_b", "time_s"}
        for name in ("torn", "channel_id", "grain_a", "grain_b"):
            assert cd[name][0].dtype == np.int32
        assert pd["displacement_m"].shape == (n_nodes, 3)
        assert np.all(cd["time_s"][0] == pytest.approx(t / rate, rel=1e-12))
        # each increment's torn set and, on the torn channels, p_a in both pressure arrays
        i = np.argmin(np.abs(hist["strain"] - t))
        torn_ch = hist["torn_channels"][i] if t > 0 else np.zeros(len(geo["channels/facet"]), bool)
        torn = cd["torn"][0].astype(bool)
        assert np.array_equal(torn, torn_ch[geo["network/triangle_channel"]])
        assert np.all(cd["pressure_mean_Pa"][0][torn] == case["material"]["p_a"])
        assert np.all(pd["pressure_Pa"][cells[0].data[torn].ravel()] == case["material"]["p_a"])
    t0, pd0, cd0 = steps[0]
    assert np.array_equal(cd0["channel_id"][0], geo["network/triangle_channel"])
    assert np.array_equal(cd0["half_width_m"][0], geo["channels/half_width_m"][geo["network/triangle_channel"]])
    pairs = geo["facets/grains"][geo["channels/facet"]][geo["network/triangle_channel"]]
    assert np.array_equal(np.column_stack([cd0["grain_a"][0], cd0["grain_b"][0]]), pairs)
    # grains: per grain its nucleus, its facets' vertices and centroids; one tetrahedron per polygon edge
    n_pts = 0
    for g in range(case["geometry"]["n_grains"]):
        fs = geo["pyramids/facet"][geo["pyramids/grain"] == g]
        n_pts += 1 + len(fs) + len(np.unique(np.concatenate([polys[f] for f in fs])))
    n_tets = sum(len(polys[f]) for f in geo["pyramids/facet"])
    points, cells, steps = read_series(out / "grains.xdmf")
    assert [t for t, _, _ in steps] == pytest.approx(want, abs=1e-12)
    assert points.shape == (n_pts, 3) and cells[0].type == "tetra" and len(cells[0].data) == n_tets
    for t, pd, cd in steps:
        assert set(pd) == {"displacement_m"} and set(cd) == {"von_mises_Pa", "grain_id", "time_s"}
        assert cd["grain_id"][0].dtype == np.int32
        i = np.argmin(np.abs(hist["strain"] - t))
        vm = hist["grain_von_mises_Pa"][i] if t > 0 else np.zeros(case["geometry"]["n_grains"])
        assert np.array_equal(cd["von_mises_Pa"][0], vm[cd["grain_id"][0]])
    # each grain's tetrahedra share its points and no other grain's
    owner = np.full(len(points), -1)
    for tet, g in zip(cells[0].data, steps[0][2]["grain_id"][0]):
        assert np.all((owner[tet] == -1) | (owner[tet] == g))
        owner[tet] = g
    assert np.all(owner >= 0)


def paraview_geometry(xdmf: Path, step: int) -> np.ndarray:
    """The point coordinates of one step as ParaView reads them: that grid's Geometry DataItem."""
    grids = [g for g in ET.parse(xdmf).getroot().iter("Grid") if g.get("GridType") == "Uniform"]
    item = grids[step].find("Geometry/DataItem")
    file, path = item.text.strip().split(":")
    with h5py.File(xdmf.parent / file) as f:
        return f[path][:]


def test_channel_nodes_of_the_last_step_lie_midway_between_the_two_grains_facet_points(run):
    # round-off: coordinates ~3e-4 m are stored in float64, so 1e-12 of the box is far above the
    # rounding (~1e-16 relative) and far below any real mismatch (openings are ~1e-7 m)
    case, s, hist, geo, out = run
    cp, ccells, csteps = read_series(out / "channels.xdmf")
    gp, gcells, gsteps = read_series(out / "grains.xdmf")
    xc = paraview_geometry(out / "channels.xdmf", -1)
    xg = paraview_geometry(out / "grains.xdmf", -1)
    # meshio's view: reference points + displacement is the same geometry
    assert np.allclose(cp + csteps[-1][1]["displacement_m"], xc, rtol=0, atol=1e-18)
    assert np.allclose(gp + gsteps[-1][1]["displacement_m"], xg, rtol=0, atol=1e-18)
    # grain of each grain point, from the tetrahedra
    owner = np.empty(len(gp), int)
    owner[gcells[0].data.ravel()] = np.repeat(gsteps[0][2]["grain_id"][0], 4)
    index = {(int(g), tuple(np.round(x / 1e-12).astype(np.int64))): k for k, (g, x) in enumerate(zip(owner, gp))}
    ga, gb = csteps[0][2]["grain_a"][0], csteps[0][2]["grain_b"][0]
    tol = 1e-12 * max(case["geometry"]["box"])
    checked = 0
    for tri, a, b in zip(ccells[0].data, ga, gb):
        for n in tri:
            key = tuple(np.round(cp[n] / 1e-12).astype(np.int64))
            ka, kb = index[(int(a), key)], index[(int(b), key)]
            assert np.linalg.norm(xc[n] - 0.5 * (xg[ka] + xg[kb])) < tol
            checked += 1
    assert checked == 3 * len(ccells[0].data)
    # the grains did rotate (so the check covers rotations): a grain's points do not all share one displacement
    d = gsteps[-1][1]["displacement_m"]
    spread = max(np.ptp(d[owner == g], axis=0).max() for g in range(case["geometry"]["n_grains"]))
    assert spread > 1e-3 * np.abs(d).max()


def test_a_killed_run_leaves_a_series_readable_up_to_its_last_step(tmp_path):
    # every increment is a step (fields at every 0.001), the run is killed with SIGKILL once 4 steps exist
    fields = ",".join(f"{0.001 * k:.3f}" for k in range(1, 40))
    cmd = [sys.executable, "-m", "workflow", "run", "gs094", "--set", *TINY, f"output.fields_at_strains=[{fields}]"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    xdmf = tmp_path / "results" / "gs094" / "channels.xdmf"
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if xdmf.exists() and xdmf.read_text().count("<Time ") >= 4:
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    out = xdmf.parent
    for name in ("channels.xdmf", "grains.xdmf"):
        _, _, steps = read_series(out / name)
        times = [t for t, _, _ in steps]
        assert len(times) >= 4 and times == sorted(times) and times[0] == 0.0
        # every step the XML names is complete: all arrays of the last one read in full
        t, pd, cd = steps[-1]
        assert all(np.all(np.isfinite(v)) for v in list(pd.values()) + [c[0] for c in cd.values()])
    # the step files on disk are the ones the XML names, or one more being written (a .part file)
    named = {g.find("Geometry/DataItem").text.split(":")[0].split("/")[-1]
             for g in ET.parse(out / "channels.xdmf").getroot().iter("Grid") if g.get("GridType") == "Uniform"}
    on_disk = {p.name for p in (out / "series").glob("step_*.h5")}
    assert named <= on_disk and len(on_disk - named) <= 1


PVPYTHON = shutil.which("pvpython")
XVFB = shutil.which("xvfb-run")


@pytest.mark.skipif(PVPYTHON is None or XVFB is None, reason="ParaView (pvpython) and xvfb-run not installed")
def test_view_py_draws_the_three_states_of_fig7(run):
    case, s, hist, geo, out = run
    for f in out.glob("fig7?.png"):
        f.unlink()
    # -a with a start number of its own: two test runs at once (a CI clone beside a checkout) otherwise race
    # for the same display and one ParaView dies creating its window
    start = str(100 + os.getpid() % 30000)
    res = subprocess.run([XVFB, "-a", "-n", start, PVPYTHON, str(out / "view.py")], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    import matplotlib.image as mpimg
    imgs = []
    for letter in "abc":
        img = mpimg.imread(out / f"fig7{letter}.png")[..., :3]
        # not blank: many distinct colours (grains in the jet map, channels in viridis, white, labels)
        colours = np.unique((img.reshape(-1, 3) * 255).astype(np.uint8), axis=0)
        assert len(colours) > 500, f"fig7{letter}.png looks blank"
        assert img.std() > 0.05
        imgs.append(img)
    for i, j in ((0, 1), (1, 2), (0, 2)):                    # three different states
        assert np.abs(imgs[i] - imgs[j]).mean() > 1e-3


RUN_XDMF_CHECK = """
import sys
from paraview.simple import XDMFReader
from paraview import servermanager
r = XDMFReader(FileNames=[sys.argv[1]])
r.UpdatePipelineInformation()
t = list(r.TimestepValues)
r.UpdatePipeline(t[-1])
d = servermanager.Fetch(r)
print(len(t), t[-1])
for i in range(d.GetNumberOfBlocks()):
    print(d.GetMetaData(i).Get(d.NAME()), d.GetBlock(i).GetNumberOfCells(), d.GetBlock(i).GetPoints().GetPoint(0)[0])
"""


@pytest.mark.skipif(PVPYTHON is None, reason="ParaView (pvpython) not installed")
def test_paraview_plays_both_meshes_from_run_xdmf(run, tmp_path):
    case, s, hist, geo, out = run
    script = tmp_path / "check.py"
    script.write_text(RUN_XDMF_CHECK)
    res = subprocess.run([PVPYTHON, str(script), str(out / "run.xdmf")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.strip().splitlines()[-3:]
    n, t_end = lines[0].split()
    gp, gcells, gsteps = read_series(out / "grains.xdmf")
    cp, ccells, csteps = read_series(out / "channels.xdmf")
    assert int(n) == len(gsteps) and float(t_end) == pytest.approx(hist["strain"][-1])
    blocks = {ln.split()[0].split("[")[0]: ln.split()[1:] for ln in lines[1:]}
    assert int(blocks["grains"][0]) == len(gcells[0].data) and int(blocks["channels"][0]) == len(ccells[0].data)
    # the last step's moved geometry, not the reference one
    x_end = paraview_geometry(out / "grains.xdmf", -1)[0, 0]
    assert float(blocks["grains"][1]) == pytest.approx(x_end, rel=1e-6)


def rotation_scene(r=2e-5):
    """Two grains along x; b may only rotate about z; the channel's facet centroid is off the centre
    line by r in y, so a channel pressure p turns b: M_z = -r p A against the shear member's k_s l_b^2."""
    sc = two_grains()
    sc.centroid = np.array([[0.5e-4, r, 0.0]])
    sc.blocked = np.ones((2, 3), bool)
    sc.blocked_rot = np.array([[True, True, True], [True, True, False]])
    return sc


def exact_angle(p, r=2e-5, d=1e-4, A=1e-8, h0=1e-6):
    # members of radius 1.5 d each: YADE's contact point is midway, l_b = d / 2; k_s = E_c A / (2 h0)
    ks = MAT.E_c * A / (2 * h0)
    return -r * p * A / (ks * (d / 2) ** 2)


def test_reference_rotation_is_the_exact_angle():
    # linear model: exact up to the regularisation drag eps = 1e-9 (relative effect ~1e-9), tolerance 1e-6
    from adapters.mechanics.reference import ReferenceMechanics
    p = 1e3
    mech = ReferenceMechanics(rotation_scene(), MAT, 1e-7, viscoplastic=False, regularisation=1e-9)
    st = mech.advance(np.array([p]), np.array([False]), 1.0)
    R = mech.grain_rotation(st)
    th = exact_angle(p)
    assert np.allclose(R[0], np.eye(3), atol=1e-15)
    assert R[1, 1, 0] == pytest.approx(np.sin(th), rel=1e-6) and R[1, 2, 2] == 1.0


@pytest.mark.yade
def test_yade_reports_the_grain_rotation():
    # theta = -6.15e-6 rad: YADE's finite rotations and the damped dynamics left after 20000 steps stay
    # well within 2% of the small-angle static answer (measured: 0.000%)
    from adapters.mechanics.yade import YadeMechanics
    p = 1e3
    with YadeMechanics(rotation_scene(), MAT, 1e-7, False, dt_step=1e-4, damping=0.7, mass_factor=4.0) as mech:
        st = mech.advance(np.array([p]), np.array([False]), 2.0)
        R = mech.grain_rotation(st)
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(R[0], np.eye(3), atol=1e-9)
    th = np.arctan2(R[1, 1, 0], R[1, 0, 0])
    assert th == pytest.approx(exact_angle(p), rel=0.02)


def test_bonded_grain_rotation_recovers_a_rigid_motion_exactly():
    from adapters.mechanics.bonded import BondedYadeMechanics
    from adapters.mechanics.base import MechState
    from adapters.mechanics.reference import rotation_matrix
    rng = np.random.default_rng(1)
    n_g, per = 3, 27
    X = rng.uniform(0, 1e-4, (n_g * per, 3))
    grain = np.repeat(np.arange(n_g), per)
    R = rotation_matrix(rng.normal(0, 0.05, (n_g, 3)))
    u = rng.normal(0, 1e-6, (n_g, 3))
    nuclei = np.stack([X[grain == g].mean(axis=0) + rng.normal(0, 1e-6, 3) for g in range(n_g)])
    x = nuclei[grain] + u[grain] + np.einsum("nij,nj->ni", R[grain], X - nuclei[grain])
    mech = BondedYadeMechanics.__new__(BondedYadeMechanics)
    mech.unit_grain, mech.n_grains_, mech.nuclei = grain, n_g, nuclei
    mech.scene = SimpleNamespace(pos=X)
    st = MechState(*(None,) * 5, positions=x, kinetic_max=0.0, elastic=0.0, time=0.0)
    assert np.allclose(mech.grain_rotation(st), R, atol=1e-12)
    assert np.allclose(mech.grain_displacement(st), u, rtol=0, atol=1e-16)
