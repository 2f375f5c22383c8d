"""The medit file FreeFEM reads (channels.write_medit), parsed back here: vertices, triangles with their
channel as region, boundary edges with their face label (1-based ids), exactly."""
import numpy as np

from workflow.config import build_case
from workflow.solidification import solidify
from adapters.network import write_medit


def test_medit_file_round_trips_the_network(tmp_path):
    net = solidify(build_case({"geometry": {"n_grains": 20, "box": [3e-4] * 3, "seed": 2}})).network
    path = tmp_path / "net.mesh"
    write_medit(net, path)
    words = path.read_text().split()
    assert words[:4] == ["MeshVersionFormatted", "2", "Dimension", "3"] and words[-1] == "End"

    def section(name, width, kind):
        i = words.index(name)
        n = int(words[i + 1])
        return np.array([kind(w) for w in words[i + 2:i + 2 + n * width]]).reshape(n, width)

    v = section("Vertices", 4, float)
    assert np.array_equal(v[:, :3], net.points) and not v[:, 3].any()     # %.17g round-trips doubles
    t = section("Triangles", 4, int)                                      # ids written as integers
    assert np.array_equal(t[:, :3], net.triangles + 1) and np.array_equal(t[:, 3], net.tri_channel + 1)
    e = section("Edges", 3, int)
    assert np.array_equal(e[:, :2], net.edges + 1) and np.array_equal(e[:, 2], net.edge_label)
    assert len(e) > 0
