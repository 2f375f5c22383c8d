"""A stand-in for yade_scripts/grains_server.py that speaks its protocol (the server's own pipes and framing,
adapters/wire.py) without YADE: the partner process of tests/unit/test_yade_adapter.py.

Answers: setup -> [N, C, dt_step, mean mass]; advance -> the ten arrays of the real server, with the
width w = 2 h0 + 1e-12 p_rel [m], the clock advanced by n_steps x step and misc = (kinetic max, elastic,
time, kinetic end, settle steps, unbalanced force ratio, DEM steps, largest grain's ratio, its index);
save/restore keep the clock; quit ends. A pressure above 1e9 Pa is answered with an error, a pressure
of exactly -1 Pa with a non-finite width. Every advance's control array is appended to the file named by $MOCK_YADE_LOG (one line of numbers).
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "yade_scripts"))

import numpy as np  # noqa: E402
from grains_server import encoded, open_pipes, requests, sender  # noqa: E402


def main():
    fin, fout = open_pipes()
    send = sender(fout)
    state = {"time": 0.0}
    for word, arrs in requests(fin):
        if word == "setup":
            pos, h0, params = arrs[0], arrs[6], arrs[10]
            state.update(pos=pos, h0=h0)
            send("ok", [np.array([len(pos), len(h0), params[7], 1.0])])
        elif word == "advance":
            p, torn, ctrl = arrs
            with open(os.environ["MOCK_YADE_LOG"], "a") as fh:
                fh.write(" ".join(repr(float(v)) for v in ctrl) + "\n")
            if np.any(p > 1e9):
                send("error", [encoded("mock: pressure above 1 GPa")])
                continue
            state["time"] += ctrl[0] * ctrl[3]
            N, C = len(state["pos"]), len(state["h0"])
            width = np.where(p == -1.0, np.nan, 2 * state["h0"] + 1e-12 * p)
            misc = np.array([1e-9, 1e-6, state["time"], 2e-10, 0.0, 1e-4, ctrl[0], 1e-3, 0])
            send("ok", [width, np.zeros(C), np.zeros(C), np.zeros(C), np.zeros((N, 3)), state["pos"], misc,
                        np.zeros((C, 3)), np.zeros((0, 3)), np.tile(np.eye(3).ravel(), N)])
        elif word == "save":
            state["saved"] = state["time"]
            send("ok")
        elif word == "restore":
            state["time"] = state["saved"]
            send("ok")
        elif word == "quit":
            send("ok")
            break
        else:
            send("error", [encoded(f"unknown command {word}")])
    os.close(fout)
    os.close(fin)


if __name__ == "__main__":
    main()
