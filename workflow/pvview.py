"""ParaView view of one tensile run: grains and channels together, and the three states of Fig. 7.

Copied into every tensile run folder as ``view.py``. Run it with ParaView's Python:

    pvpython results/<case>/view.py              # a display (or: xvfb-run -a pvpython ...)
    pvpython results/<case>/view.py --no-png     # only build the pipeline (GUI: Python Shell > Run Script)

It opens ``grains.xdmf`` and ``channels.xdmf`` (temporal collections, time = strain) side by side with
one camera: left the grains coloured by their von Mises stress [MPa] (cell data von_mises_Pa), right
the intact channels coloured by the liquid pressure [MPa] (point data pressure_Pa) with the torn
channels white, as in the paper's Fig. 7. It saves the paper's three states next to itself: ``fig7a.png``
(the step before the first tear), ``fig7b.png`` (propagation: halfway in strain between the first tear
and sigma_max; the first tear when no step lies between) and ``fig7c.png`` (sigma_max); a series without
these steps
(a run killed early) gives its first, middle and last steps instead. Only ParaView's own modules
are used (paraview.simple; tested with ParaView 5.11).
"""
import os
import sys
import xml.etree.ElementTree as ET

from paraview.simple import (ColorBy, CreateRenderView, CreateLayout, GetAnimationScene, GetColorTransferFunction,
                             GetScalarBar, Hide, OpenDataFile, Render, SaveScreenshot, Show, Text, Threshold)

HERE = os.path.dirname(os.path.abspath(__file__))
STATES = (("a", "before the first tear"), ("b", "propagation"), ("c", "sigma_max"))
SIZE = (1400, 600)


def steps():
    """(strain, name) of each step of the channel series, in time order."""
    root = ET.parse(os.path.join(HERE, "channels.xdmf")).getroot()
    out = []
    for grid in root.iter("Grid"):
        if grid.get("GridType") == "Uniform":
            out.append((float(grid.find("Time").get("Value")), grid.get("Name")))
    return sorted(out)


def fig7_times(all_steps):
    """(letter, strain, what) of the three states; without a propagation step (sigma_max at, before or
    one increment after the first tear), (b) is the first tear."""
    def find(label):    # a step's name is "strain 0.01500 (why, why, ...)"
        hit = [t for t, name in all_steps if label in name[name.find("(") + 1:name.rfind(")")].split(", ")]
        return hit[0] if hit else None
    picks = [(letter, find(label), label) for letter, label in STATES]
    if picks[1][1] is None and find("first tear") is not None:
        picks[1] = ("b", find("first tear"), "first tear")
    if any(t is None for _, t, _ in picks):
        ts = [t for t, _ in all_steps]
        picks = [("a", ts[0], "first step"), ("b", ts[len(ts) // 2], "middle step"), ("c", ts[-1], "last step")]
    return picks


def threshold(src, lo, hi):
    th = Threshold(Input=src)
    th.Scalars = ["CELLS", "torn"]
    if hasattr(th, "LowerThreshold"):       # ParaView >= 5.10
        th.LowerThreshold, th.UpperThreshold = lo, hi
    else:                                   # pragma: no cover (older ParaView)
        th.ThresholdRange = [lo, hi]
    return th


def build():
    grains = OpenDataFile(os.path.join(HERE, "grains.xdmf"))
    channels = OpenDataFile(os.path.join(HERE, "channels.xdmf"))
    for r in (grains, channels):
        r.UpdatePipelineInformation()
    scene = GetAnimationScene()
    scene.UpdateAnimationUsingDataTimeSteps()
    layout = CreateLayout("hottear")
    left = CreateRenderView()
    right = CreateRenderView()
    layout.AssignView(0, left)
    layout.SplitHorizontal(0, 0.5)
    layout.AssignView(2, right)
    layout.SetSize(*SIZE)
    g = Show(grains, left)
    ColorBy(g, ("CELLS", "von_mises_Pa"))
    vm = GetColorTransferFunction("von_mises_Pa")
    vm.ApplyPreset("Jet", True)
    intact = threshold(channels, 0, 0)
    torn = threshold(channels, 1, 1)
    c = Show(intact, right)
    ColorBy(c, ("POINTS", "pressure_Pa"))
    pr = GetColorTransferFunction("pressure_Pa")
    pr.ApplyPreset("Viridis (matplotlib)", True)     # no white in it: white is for the torn channels
    t = Show(torn, right)
    t.ColorArrayName = ["POINTS", ""]
    t.AmbientColor = t.DiffuseColor = [1.0, 1.0, 1.0]
    t.Ambient, t.Diffuse = 1.0, 0.0                 # flat white, not shaded grey
    for lut, view, title in ((vm, left, "von Mises [Pa]"), (pr, right, "liquid pressure [Pa]")):
        bar = GetScalarBar(lut, view)
        bar.Title, bar.ComponentTitle = title, ""
        bar.Visibility = 1
    label_l, label_r = Text(), Text()
    Show(label_l, left)
    Show(label_r, right)
    for v in (left, right):
        v.CameraPosition = [2.2, -1.6, 1.4]     # direction only; ResetCamera fits the box
        v.CameraFocalPoint = [0.0, 0.0, 0.0]
        v.CameraViewUp = [0.0, 0.0, 1.0]
        v.ResetCamera()
        v.OrientationAxesVisibility = 1
    right.CameraPosition, right.CameraFocalPoint = left.CameraPosition, left.CameraFocalPoint
    return dict(grains=grains, channels=channels, intact=intact, torn=torn, left=left, right=right, layout=layout,
                vm=vm, pr=pr, labels=(label_l, label_r), scene=scene)


def cell_range(src, name, time):
    from paraview import servermanager
    src.UpdatePipeline(time)
    data = servermanager.Fetch(src)
    arr = data.GetCellData().GetArray(name) if data is not None else None
    return arr.GetRange() if arr is not None and arr.GetNumberOfTuples() else None


def point_range(src, name, time):
    from paraview import servermanager
    src.UpdatePipeline(time)
    data = servermanager.Fetch(src)
    arr = data.GetPointData().GetArray(name) if data is not None else None
    return arr.GetRange() if arr is not None and arr.GetNumberOfTuples() else None


def torn_count(src, time):
    """Number of torn channels at ``time`` (distinct channel_id among the torn triangles)."""
    from paraview import servermanager
    src.UpdatePipeline(time)
    data = servermanager.Fetch(src)
    arr = data.GetCellData().GetArray("channel_id") if data is not None else None
    if arr is None:
        return 0
    return len({int(arr.GetValue(i)) for i in range(arr.GetNumberOfTuples())})


def save_fig7(p):
    picks = fig7_times(steps())
    # one colour scale for the three states (as in Fig. 7)
    vr = [cell_range(p["grains"], "von_mises_Pa", t) for _, t, _ in picks]
    prr = [r for r in (point_range(p["intact"], "pressure_Pa", t) for _, t, _ in picks) if r]
    vmax = max(r[1] for r in vr if r) if any(vr) else 1.0
    p["vm"].RescaleTransferFunction(0.0, max(vmax, 1e-9))
    if prr:
        p["pr"].RescaleTransferFunction(min(r[0] for r in prr), max(max(r[1] for r in prr), min(r[0] for r in prr) + 1))
    saved = []
    for letter, t, what in picks:
        p["scene"].AnimationTime = t
        ts = cell_range(p["grains"], "time_s", t)
        secs = f", t = {ts[0]:.1f} s" if ts else ""
        p["labels"][0].Text = f"({letter}) {what}: strain {t:.4f}{secs}\ngrains: von Mises stress"
        p["labels"][1].Text = f"channels: liquid pressure, {torn_count(p['torn'], t)} torn channels white"
        Render(p["left"])
        Render(p["right"])
        path = os.path.join(HERE, f"fig7{letter}.png")
        SaveScreenshot(path, p["layout"], ImageResolution=list(SIZE))
        saved.append(path)
    return saved


if __name__ == "__main__":
    pipeline = build()
    if "--no-png" not in sys.argv[1:]:
        for f in save_fig7(pipeline):
            print(f)
