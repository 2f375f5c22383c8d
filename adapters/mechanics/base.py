"""The mechanics-solver interface and the scene description every mechanics solver receives.

A scene is built from the microstructure and the case: per grain its nucleus, volume, blocked degrees
of freedom (rollers) and imposed velocity (the pulled face); per channel its grain pair, facet area,
unit normal (grain a -> b), centroid and initial half-width. Supports per box face
(``mechanics.bc_<face>``): ``roller`` blocks the face-normal displacement of the grains that have a
facet on that face and their rotations about the in-plane axes (a symmetry plane), ``pulled`` imposes strain_rate * L along the face normal on them, ``free`` nothing.

With solidification during the test the half-widths h0 change between increments
(:meth:`MechanicsSolver.set_half_width`); ``MechScene.h0`` stays the initial one.
Every solver advances one increment under given channel pressures and returns a :class:`MechState`:
per-channel full width w = max(0, 2 h0 + (u_b - u_a) . n) [m], contact forces, face reactions [N], and
the rigid motion of each grain (translation u_g [m], rotation R_g about the nucleus [-]).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..network import FACES
from ..process import Closable


class NoEquilibrium(FloatingPointError):
    """The grains have no static equilibrium under the given pressures, supports and torn set (a static
    solver's Newton iteration found none): the coupling loop treats it as lost equilibrium."""


@dataclass
class MechScene:
    pos: np.ndarray        # (N, 3) [m]
    vol: np.ndarray        # (N,) [m3]
    pairs: np.ndarray      # (C, 2)
    area: np.ndarray       # (C,) [m2]
    normal: np.ndarray     # (C, 3)
    centroid: np.ndarray   # (C, 3) [m]
    h0: np.ndarray         # (C,) [m]
    blocked: np.ndarray    # (N, 3) bool, translations
    blocked_rot: np.ndarray  # (N, 3) bool, rotations
    vimp: np.ndarray       # (N, 3) [m/s]
    on_face: np.ndarray    # (N, 6) bool: grain has a facet on that box face
    box: np.ndarray        # (3,) [m]
    pulled_face: int       # index into FACES, or -1


def supports(on_face: np.ndarray, mechanics, length: np.ndarray):
    """Blocked translations (n, 3), blocked rotations (n, 3), imposed velocities (n, 3) [m/s] and the
    pulled face (or -1) of bodies with ``on_face`` (n, 6), for the case's [mechanics] settings:
    ``roller`` and ``pulled`` faces are symmetry planes (no normal displacement, no rotation about the
    in-plane axes), a ``pulled`` one moves outwards at strain_rate x ``length`` [m] along its axis."""
    n = len(on_face)
    blocked = np.zeros((n, 3), dtype=bool)
    blocked_rot = np.zeros((n, 3), dtype=bool)
    vimp = np.zeros((n, 3))
    pulled = -1
    for j, name in enumerate(FACES):
        kind = getattr(mechanics, f"bc_{name}")
        ax = j // 2
        if kind in ("roller", "pulled"):
            blocked[on_face[:, j], ax] = True
            for other in range(3):
                if other != ax:
                    blocked_rot[on_face[:, j], other] = True
        if kind == "pulled":
            sign = 1.0 if j % 2 == 1 else -1.0
            vimp[on_face[:, j], ax] = sign * mechanics.strain_rate * length[ax]
            pulled = j
    return blocked, blocked_rot, vimp, pulled


def build_scene(mechanics, box, ms) -> MechScene:
    """The lumped scene of the microstructure ``ms`` in ``box`` [m] under the [mechanics] settings."""
    t = ms.tess
    n = t.n_grains
    face = t.boundary_face()
    on_face = np.zeros((n, 6), dtype=bool)
    bnd = np.nonzero(face >= 0)[0]
    on_face[t.facet_grains[bnd, 0], face[bnd]] = True
    box = np.asarray(box, float)
    blocked, blocked_rot, vimp, pulled = supports(on_face, mechanics, box)
    if not mechanics.rotations:
        blocked_rot[:] = True
    ch = ms.channels
    f = ch.facet
    return MechScene(pos=t.nuclei.copy(), vol=t.grain_volume.copy(), pairs=t.facet_grains[f].copy(),
                     area=t.facet_area[f].copy(), normal=t.facet_normal[f].copy(), centroid=t.facet_centroid[f].copy(),
                     h0=ch.half_width.copy(), blocked=blocked, blocked_rot=blocked_rot, vimp=vimp, on_face=on_face, box=box, pulled_face=pulled)


@dataclass
class MechState:
    width: np.ndarray          # (C,) full channel width [m]
    normal_force: np.ndarray   # (C,) contact force [N]
    shear_force: np.ndarray    # (C,) [N]
    overlap: np.ndarray        # (C,) interpenetration beyond closure [m]
    grain_force: np.ndarray    # (N, 3) total force on each grain [N]
    positions: np.ndarray      # (N, 3) [m]
    kinetic_max: float         # [J] largest fluctuating kinetic energy sampled in the increment
    elastic: float             # [J]
    time: float                # [s]
    contact_force_b: np.ndarray | None = None   # (C, 3) contact + shear force on grain b of each channel [N]
    rotation: np.ndarray | None = None          # (N, 3, 3) rotation of each body since the start [-]
    kinetic_end: float | None = None  # [J] fluctuating kinetic energy at the end of the increment (the state)

    @property
    def kinetic_state(self) -> float:
        """Kinetic energy of the state the increment ends in [J] (the largest sample if not measured)."""
        return self.kinetic_max if self.kinetic_end is None else self.kinetic_end

    def grain_stress(self, scene: MechScene, p_rel: np.ndarray) -> np.ndarray:
        """Love-Weber stress of each grain (N, 3, 3) [Pa] from the channel forces acting on it.

        sigma_g = (1/V_g) sum_c sym(F_c,g (x) (x_c - x_g)), F_c,g = contact + shear + pressure force of
        channel c on grain g, x_c its facet centroid (tension positive).
        """
        a, b = scene.pairs[:, 0], scene.pairs[:, 1]
        fp_a = -(p_rel * scene.area)[:, None] * scene.normal          # pressure force on a
        f_b = self.contact_force_b - fp_a                              # on b: contact + (+p A n)
        f_a = -self.contact_force_b + fp_a
        x = self.positions
        S = np.zeros((len(x), 3, 3))
        np.add.at(S, a, np.einsum("ci,cj->cij", f_a, scene.centroid - x[a]))
        np.add.at(S, b, np.einsum("ci,cj->cij", f_b, scene.centroid - x[b]))
        S = 0.5 * (S + S.transpose(0, 2, 1)) / scene.vol[:, None, None]
        return S


    def reaction(self, scene: MechScene, face: int) -> float:
        """Force the support of ``face`` exerts along its outward normal [N] (tension positive)."""
        ax = face // 2
        sign = 1.0 if face % 2 == 1 else -1.0
        sel = scene.on_face[:, face] & scene.blocked[:, ax]
        return float(-sign * self.grain_force[sel, ax].sum())

    def stress(self, scene: MechScene, face: int) -> float:
        """Normal stress on ``face`` from its support reaction [Pa], tension positive."""
        ax = face // 2
        others = [a for a in range(3) if a != ax]
        return self.reaction(scene, face) / (scene.box[others[0]] * scene.box[others[1]])


class MechanicsSolver(Closable):
    """Interface: advance(p_rel, torn, dt) -> MechState; save(); restore(); close(). ``scene`` is the
    MechScene it solves; ``last_regularisation`` is the largest regularisation force over the largest
    contact force of the last advance, for solvers that regularise (None otherwise);
    ``dem_steps_taken`` the DEM steps of all advances of this process and ``dem_advances`` their number,
    for solvers that step (None otherwise); ``last_dem_steps`` the DEM steps, ``last_unbalanced`` the
    unbalanced force ratio of the last advance's end state (the mean over the free grains) and
    ``last_unbalanced_grain`` the largest grain's (DEM solvers; NaN otherwise), ``last_unbalanced_at``
    that grain (-1: none)."""

    name = "abstract"
    scene: MechScene
    last_regularisation: float | None = None
    dem_steps_taken: int | None = None
    dem_advances: int = 0
    last_unbalanced: float = float("nan")
    last_unbalanced_grain: float = float("nan")
    last_unbalanced_at: int = -1
    last_dem_steps: float = float("nan")

    def grain_von_mises(self, st: MechState, p_rel) -> np.ndarray:
        """Von Mises stress of each grain [Pa] (Love-Weber over the forces on the grain)."""
        return von_mises(st.grain_stress(self.scene, p_rel))

    def grain_displacement(self, st: MechState) -> np.ndarray:
        """Translation of each grain's nucleus since the start (N, 3) [m]."""
        return st.positions - self.scene.pos

    def grain_rotation(self, st: MechState) -> np.ndarray:
        """Rotation of each grain since the start (N, 3, 3), about its nucleus: a point X of grain g is
        at x_g + u_g + R_g (X - x_g). Identity for a solver that reports none (rotations blocked)."""
        if st.rotation is None:
            return np.broadcast_to(np.eye(3), (len(self.scene.pos), 3, 3)).copy()
        return np.asarray(st.rotation, float)

    def advance(self, p_rel: np.ndarray, torn: np.ndarray, dt: float, relax: bool = True) -> MechState:
        raise NotImplementedError  # pragma: no cover

    def set_half_width(self, h0: np.ndarray) -> None:
        """The solidified half-width of every channel from now on (solidification during the test,
        adapters/coupling/solidifying.py): w = max(0, 2 h0 + (u_b - u_a) . n), the contact closing at the new
        gap, the shear stiffness E_c A / (2 max(h0, h_min)). Part of the saved state."""
        raise NotImplementedError(f"the {self.name} mechanics has no solidification during the test")

    def save(self) -> None:
        raise NotImplementedError  # pragma: no cover

    def restore(self) -> None:
        raise NotImplementedError  # pragma: no cover


def von_mises(S: np.ndarray) -> np.ndarray:
    dev = S - np.trace(S, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    return np.sqrt(1.5 * np.einsum("gij,gij->g", dev, dev))
