"""Acceleration of the implicit coupling iterations x_{k+1} = H(x_k) (H: mechanics then flow).

Residual r_k = H(x_k) - x_k. Schemes (as preCICE names them):
- constant:  x_{k+1} = x_k + w r_k
- aitken:    w_k = -w_{k-1} r_{k-1}.(r_k - r_{k-1}) / |r_k - r_{k-1}|^2 (Irons-Tuck); each increment starts
             from min(w, |last w_k|)
- iqn-ils:   columns V_i = r_k - r_i, W_i = H(x_k) - H(x_i) of this increment's iterates;
             alpha = argmin |V alpha + r_k| (least squares, numpy's lstsq), x_{k+1} = H(x_k) + W alpha;
             first step constant. Columns from previous increments with as many clusters are reused
             (``reuse`` increments), the oldest dropped first; columns that make V ill-conditioned are
             filtered (Gram-Schmidt in order, newest first: a column whose part orthogonal to the kept
             ones is below eps of its norm is dropped). When tears change the clusters the loop calls
             ``forget()``, which drops every column, or, with coupling.reuse_across_tears,
             ``remap(P)``, which carries every column onto the new clusters: V <- P V, W <- P W, where
             P (m_new x m_old) gives each new cluster the area-weighted mean of the old clusters its
             channels belonged to (Clusters.transfer); the next iterate then starts a new column.
Convergence (preCICE-style): relative |r| / |H(x)| < rel_tol, or absolute RMS(r) < abs_tol.
"""
from __future__ import annotations

import numpy as np


class Accelerator:
    def __init__(self, omega: float = 0.5):
        self.omega = omega

    def start_increment(self) -> None:
        pass

    def forget(self) -> None:
        """Drop what was learnt about the operator (it changed: tears, new clusters)."""
        self.start_increment()

    def remap(self, P: np.ndarray) -> None:
        """The clusters changed; ``P`` (m_new x m_old) maps a vector on the old clusters onto the new ones.
        What cannot be carried over is forgotten (here: everything)."""
        self.forget()

    def next(self, x: np.ndarray, hx: np.ndarray) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover

    _STATE: tuple = ()      # the attributes that carry over from one increment to the next

    def checkpoint_state(self) -> dict:
        """What the accelerator has learnt, as plain arrays and numbers (None where unset)."""
        out = {}
        for name in self._STATE:
            v = getattr(self, name, None)
            out[name] = [list(map(np.copy, item)) if isinstance(item, tuple) else np.copy(item) for item in v] \
                if isinstance(v, list) else (None if v is None else np.copy(v))
        return out

    def restore_state(self, d: dict) -> None:
        for name in self._STATE:
            v = d[name]
            if name == "old_V":
                v = [(np.array(V), np.array(W)) for V, W in v]
            elif isinstance(v, list):
                v = [np.array(a) for a in v]
            elif v is not None:
                v = np.array(v)
                v = float(v) if v.ndim == 0 else v
            setattr(self, name, v)


class ConstantRelaxation(Accelerator):
    name = "constant"

    def next(self, x, hx):
        return x + self.omega * (hx - x)


class Aitken(Accelerator):
    name = "aitken"
    _STATE = ("w", "r_old")

    def start_increment(self):
        # start from the last factor found (bounded by the initial one): for a stiff problem it is the
        # right scale, the initial relaxation is not
        self.r_old = None
        last = getattr(self, "w", None)
        self.w = self.omega if last is None else min(self.omega, abs(last))

    def next(self, x, hx):
        r = hx - x
        if self.r_old is not None:
            dr = r - self.r_old
            den = float(dr @ dr)
            if den > 0:
                self.w = -self.w * float(self.r_old @ dr) / den
        self.r_old = r
        return x + self.w * r


class IQNILS(Accelerator):
    name = "iqn-ils"
    _STATE = ("old_V", "V", "W", "r_ref", "hx_ref")

    def __init__(self, omega: float = 0.5, reuse: int = 8, eps: float = 1e-3):
        super().__init__(omega)
        self.reuse = reuse
        self.eps = eps
        self.old_V: list = []   # per past increment: (V, W)
        self.start_increment()

    def start_increment(self):
        if getattr(self, "V", None):
            self.old_V.insert(0, (np.column_stack(self.V), np.column_stack(self.W)))
            self.old_V = self.old_V[: self.reuse]
        self.V, self.W = [], []
        self.r_ref = None
        self.hx_ref = None

    def next(self, x, hx):
        r = hx - x
        if self.r_ref is not None:
            self.V.insert(0, r - self.r_ref)
            self.W.insert(0, hx - self.hx_ref)
        self.r_ref, self.hx_ref = r, hx
        old = [(V, W) for V, W in self.old_V if V.shape[0] == len(r)]
        cols_V = list(self.V) + [v for V, _ in old for v in V.T]
        cols_W = list(self.W) + [w for _, W in old for w in W.T]
        if not cols_V:
            return x + self.omega * r
        V = np.column_stack(cols_V)
        W = np.column_stack(cols_W)
        keep = self._filter(V)
        V, W = V[:, keep], W[:, keep]
        if V.shape[1] == 0:
            return x + self.omega * r
        alpha, *_ = np.linalg.lstsq(V, -r, rcond=None)
        return hx + W @ alpha

    def forget(self):
        self.old_V = []
        self.V, self.W = [], []
        self.start_increment()

    def remap(self, P):
        """Every column, of this increment and of the reused ones, carried onto the new clusters (V <- P V,
        W <- P W); the next iterate's residual is not differenced against the last one, which belongs to
        the old operator."""
        self.V = [P @ v for v in self.V]
        self.W = [P @ w for w in self.W]
        self.old_V = [(P @ V, P @ W) for V, W in self.old_V if V.shape[0] == P.shape[1]]
        self.r_ref = self.hx_ref = None

    def _filter(self, V):
        keep = []
        Q = np.zeros((V.shape[0], 0))
        for j in range(V.shape[1]):
            v = V[:, j] - Q @ (Q.T @ V[:, j])
            nv = np.linalg.norm(v)
            if nv > self.eps * max(np.linalg.norm(V[:, j]), 1e-300):
                Q = np.column_stack([Q, v / nv])
                keep.append(j)
        return keep


def make_accelerator(name: str, omega: float) -> Accelerator:
    return {"constant": ConstantRelaxation, "aitken": Aitken, "iqn-ils": IQNILS}[name](omega)


def converged(x: np.ndarray, hx: np.ndarray, rel_tol: float, abs_tol: float) -> tuple[bool, float, float]:
    r = hx - x
    nr = float(np.linalg.norm(r))
    rel = nr / max(float(np.linalg.norm(hx)), 1e-300)
    rms = nr / np.sqrt(max(len(r), 1))
    return (rel < rel_tol or rms < abs_tol), rel, rms
