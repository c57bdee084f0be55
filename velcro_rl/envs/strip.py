"""The velcro strip: an overdamped spring network with breakable hooks, integrated implicitly.

Why not plain MuJoCo bodies: a real strip of this size weighs tens of grams (0.19 g per node), and
MuJoCo treats a spring between two bodies in different kinematic trees explicitly (its implicit
integrators keep only the damping derivatives between a body and its ancestors). A 0.19 g node on a
2e4 N/m link is then stable only below ~0.1 ms steps; soft constraints are no way out, because their
stiffness scales with the (tiny) mass. The authors' model pays for this with 1e-4 s steps.

So the strip gets its own integrator. Its inertial forces are negligible against the peeling forces
(40 g accelerating at a few m/s^2 against tens of newtons), so each node follows overdamped dynamics

    c * dx/dt = -dE/dx + m g,

where ``E`` sums tension-only in-plane links (spring-dampers between 4-neighbours, no resistance to
compression: fabric buckles), the hooks (isotropic springs to the anchors while attached), the links
from the first column to the handle, and a one-sided penalty that keeps nodes above the surface. ``c``
is a small drag (relaxation time ``c / k_hook`` of tens of microseconds), so the strip is in
quasi-static equilibrium at every step. Each step is one linearly implicit (backward) Euler step,
``(c / dt + H) dx = -grad E + m g``, with the positive semi-definite part of the Hessian ``H``: a
banded system (nodes ordered column by column) solved with LAPACK's banded Cholesky, which is stable
at any timestep.

The handle, gripper, fingers and their contacts stay in MuJoCo. The handle links appear on both
sides with the same stiffness: here with the handle's attachment points held fixed, and in MuJoCo as
the handle's rigid-body coupling (``handle_wrench``, ``handle_stiffness``), so forces are equal and
opposite.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.linalg import lapack
from threadpoolctl import ThreadpoolController

# The strip's banded systems are small: BLAS threads only add overhead, and on shared cores far more
# than that (10-20x measured here with 2 threads under load). Each step runs single-threaded.
_BLAS = ThreadpoolController().select(user_api="blas")


@dataclasses.dataclass(frozen=True)
class StripParams:
    """Physical parameters of the strip (SI units)."""

    link_stiffness: float = 2.0e4
    hook_stiffness: float = 400.0
    hook_break_length: float = 0.01
    hook_shear_break_length: float = 0.05
    surface_stiffness: float = 2.0e4
    node_mass: float = 0.04 / 216
    drag: float = 0.01
    gravity: float = 9.81
    window_columns: int = 12
    """Attached columns beyond the first attached one that are solved for; the rest stay at their
    anchors (a hook's load decays over ~sqrt(link_stiffness / hook_stiffness) columns, 3.5 by
    default, so 12 columns leave their displacement well under 1 %). 0 solves every column."""


class Strip:
    """State and integrator of one strip.

    Args:
      anchors: [columns, rows, 3] rest positions of the nodes (world frame), which are also the hooks'
        anchors.
      normals: [columns, rows, 3] unit outward surface normals at the anchors.
      surface_points: [columns, rows, 3] surface points below the anchors.
      handle_points: [rows, 3] rest positions of the handle's attachment points.
      params: physical parameters.
    """

    def __init__(self, anchors, normals, surface_points, handle_points, params: StripParams):
        self.params = params
        self.columns, self.rows = anchors.shape[:2]
        self.num_nodes = self.columns * self.rows
        self._n = 3 * self.num_nodes
        self._kd = 3 * self.rows + 2  # half bandwidth: a node couples to the next column's node
        # Node index = column * rows + row.
        idx = np.arange(self.num_nodes).reshape(self.columns, self.rows)
        along = np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)
        across = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)
        self.link_nodes = np.concatenate([along, across])  # [L, 2], first < second
        self.handle_nodes = idx[0].copy()
        self._build_scatter_indices()
        self.set_rest(anchors, normals, surface_points, handle_points)

    # ----------------------------------------------------------------------------------------------
    def set_rest(self, anchors, normals, surface_points, handle_points) -> None:
        """Moves the strip to a new geometry: rest pose, rest lengths, all hooks attached."""
        self.anchors = np.asarray(anchors, float).reshape(-1, 3).copy()
        self.normals = np.asarray(normals, float).reshape(-1, 3).copy()
        self.surface_points = np.asarray(surface_points, float).reshape(-1, 3).copy()
        a, b = self.link_nodes.T
        self.rest_lengths = np.linalg.norm(self.anchors[b] - self.anchors[a], axis=1)
        self.handle_rest_lengths = np.linalg.norm(self.anchors[self.handle_nodes] - handle_points, axis=1)
        self.reset()

    def reset(self) -> None:
        """All hooks attached, nodes at their anchors."""
        self.positions = self.anchors.copy()
        self.attached = np.ones(self.num_nodes, bool)
        self._handle_response = np.zeros((self._n, 6))
        self._handle_lever = 0.0

    # ----------------------------------------------------------------------------------------------
    def _build_scatter_indices(self) -> None:
        """Flat indices into LAPACK's upper banded storage for every Hessian entry we assemble."""
        n, kd = self._n, self._kd

        def band_index(i, j):  # i <= j
            return (kd + i - j) * n + j

        r, c = np.triu_indices(3)
        self._upper_r, self._upper_c = r, c
        a, b = self.link_nodes.T
        # Per link: upper entries of the (a, a) and (b, b) blocks, all entries of the (a, b) block.
        diag_a = band_index(3 * a[:, None] + r, 3 * a[:, None] + c)
        diag_b = band_index(3 * b[:, None] + r, 3 * b[:, None] + c)
        rr, cc = np.divmod(np.arange(9), 3)
        off = band_index(3 * a[:, None] + rr, 3 * b[:, None] + cc)
        self._link_index = np.concatenate([diag_a, diag_b, off], 1)  # [L, 21]
        self._slack_tolerance = 1e-4  # m: how far a step may stretch a link it treated as slack
        self._max_node_step = 0.02  # m
        self._line_search_steps = 8
        self._line_search_above = 0.002  # m: steps whose largest node move is below this skip it
        self._handle_dofs = (3 * self.handle_nodes[:, None] + np.arange(3)).ravel()
        nodes = np.arange(self.num_nodes)
        self._node_block_index = band_index(3 * nodes[:, None] + r, 3 * nodes[:, None] + c)  # [N, 6]
        self._main_diagonal = band_index(np.arange(n), np.arange(n))
        self._band_size = (kd + 1) * n

    @staticmethod
    def _springs(delta: np.ndarray, rest: np.ndarray, stiffness: float, tension_only: bool = True):
        """Springs along ``delta``: ``(tension, unit, length)``; tension-only springs go slack below
        their rest length."""
        length = np.sqrt(np.einsum("ij,ij->i", delta, delta))
        unit = delta / np.maximum(length, 1e-12)[:, None]
        tension = stiffness * (length - rest)
        if tension_only:
            np.maximum(tension, 0.0, out=tension)
        return tension, unit, length

    @staticmethod
    def _spring_blocks(tension, unit, length, stiffness: float) -> np.ndarray:
        """[S, 3, 3] positive semi-definite stiffness blocks of stretched springs."""
        outer = unit[:, :, None] * unit[:, None, :]
        geometric = (np.maximum(tension, 0.0) / np.maximum(length, 1e-12))[:, None, None]
        blocks = (stiffness - geometric) * outer
        blocks[:, [0, 1, 2], [0, 1, 2]] += geometric[:, :, 0]
        return blocks

    def step(self, handle_points: np.ndarray, handle_centre: np.ndarray, dt: float) -> None:
        """Advances the strip by ``dt`` with the handle's attachment points held at ``handle_points``.

        Also refreshes the handle coupling: :attr:`handle_wrench` (force and torque about
        ``handle_centre`` that the strip exerts on the handle now) and :attr:`handle_stiffness`, the
        6x6 stiffness of that wrench against a small rigid motion of the handle (translation, rotation
        vector) within the next ``dt``. The physics applies ``wrench - stiffness @ motion`` to the
        handle at every MuJoCo step in between, which keeps the strip-handle coupling stable at
        MuJoCo's timestep while the strip itself is solved less often.
        """
        with _BLAS.limit(limits=1):
            self._step(handle_points, handle_centre, dt)

    def _step(self, handle_points: np.ndarray, handle_centre: np.ndarray, dt: float) -> None:
        p = self.params
        x = self.positions
        a, b = self.link_nodes.T
        n_nodes = self.num_nodes

        # Forces: links (tension-only), handle links, hooks, surface penalty, gravity.
        tension, unit, length = self._springs(x[b] - x[a], self.rest_lengths, p.link_stiffness)
        pull = tension[:, None] * unit
        force = np.stack([np.bincount(a, pull[:, c], n_nodes) - np.bincount(b, pull[:, c], n_nodes)
                          for c in range(3)], 1)
        force[:, 2] -= p.node_mass * p.gravity
        # The handle clamps the strip's end: its links also resist compression, which keeps the
        # handle's coupling stiffness continuous (the coupling is linearised between strip steps).
        h_tension, h_unit, h_length = self._springs(x[self.handle_nodes] - handle_points,
                                                    self.handle_rest_lengths, p.link_stiffness, tension_only=False)
        force[self.handle_nodes] -= h_tension[:, None] * h_unit
        hooked = self.attached
        hook_stretch = x[hooked] - self.anchors[hooked]
        force[hooked] -= p.hook_stiffness * hook_stretch
        depth = np.einsum("ij,ij->i", x - self.surface_points, self.normals)
        below = np.flatnonzero(depth < 0)
        force[below] -= p.surface_stiffness * depth[below, None] * self.normals[below]

        # Matrix c/dt + H in upper banded storage. A linearised step ignores slack links and nodes
        # above the surface, and could overstretch the ones or push the others through it; so the
        # step is re-solved with such links counted taut and such nodes held at the surface (an
        # active-set iteration, rarely more than one pass). Both are conservative: they only add
        # stiffness, never force.
        r, c = self._upper_r, self._upper_c
        handle_k = self._spring_blocks(h_tension, h_unit, h_length, p.link_stiffness)
        diagonal = np.full(self._n, p.drag / dt)
        diagonal[np.repeat(hooked, 3)] += p.hook_stiffness
        n = self._active_dofs()
        active = tension > 0
        on_surface = depth < 0
        for _ in range(4):
            taut = np.flatnonzero(active)
            link_k = self._spring_blocks(tension[taut], unit[taut], length[taut], p.link_stiffness)
            values = np.concatenate([link_k[:, r, c], link_k[:, r, c], -link_k.reshape(-1, 9)], 1).ravel()
            band = np.bincount(self._link_index[taut].ravel(), weights=values, minlength=self._band_size).astype(float)
            node_blocks = np.zeros((n_nodes, 3, 3))
            node_blocks[self.handle_nodes] += handle_k
            normals_on = self.normals[on_surface]
            node_blocks[on_surface] += p.surface_stiffness * normals_on[:, :, None] * normals_on[:, None, :]
            band += np.bincount(self._node_block_index.ravel(), weights=node_blocks[:, r, c].ravel(),
                                minlength=self._band_size)
            band[self._main_diagonal] += diagonal
            # Solve only the leading columns (nodes are ordered column by column): the peeled part
            # and a window of attached columns; nodes beyond the window are held where they are.
            factor, info = lapack.dpbtrf(band.reshape(self._kd + 1, self._n)[:, :n])
            if info != 0:
                self.positions = np.full_like(x, np.nan)  # flagged as diverged by the physics
                return
            delta, _ = lapack.dpbtrs(factor, force.ravel()[:n])
            positions = x.copy()
            positions.reshape(-1)[:n] += delta
            new_delta = positions[b] - positions[a]
            new_length = np.sqrt(np.einsum("ij,ij->i", new_delta, new_delta))
            overstretched = ~active & (new_length > self.rest_lengths + self._slack_tolerance)
            through = ~on_surface & (np.einsum("ij,ij->i", positions - self.surface_points, self.normals)
                                     < -self._slack_tolerance)
            if not (overstretched.any() or through.any()):
                break
            active |= overstretched
            on_surface |= through
        # The step is the minimiser of the step energy (see step_energy), which is convex apart
        # from the handle links, so the Newton step above is a descent direction. A trust region
        # (no node moves more than max_node_step) and a backtracking line search keep a bad
        # linearisation, e.g. just after hooks let go, from throwing the strip: without them a
        # nearly slack flap could overshoot and snap taut with a spurious force spike.
        largest = np.abs(delta).max() if delta.size else 0.0
        scale = min(1.0, self._max_node_step / largest) if largest > 0 else 1.0
        if largest > self._line_search_above:  # small steps are well linearised: no check needed
            slope = -float(force.ravel()[:n] @ delta)  # directional derivative of the energy (< 0)
            energy0 = self._energy(tension, h_tension, hook_stretch, depth, x, 0.0)
            for _ in range(self._line_search_steps):
                positions = x.copy()
                positions.reshape(-1)[:n] += scale * delta
                if self.step_energy(positions, x, handle_points, dt) <= energy0 + 1e-4 * scale * slope:
                    break
                scale *= 0.5
        elif scale < 1.0:
            positions = x.copy()
            positions.reshape(-1)[:n] += scale * delta
        self.positions = positions

        # Condensed coupling of the handle: G maps a rigid handle motion to its points' motion.
        rho = handle_points - handle_centre
        self._handle_lever = float(np.sqrt(np.einsum("ij,ij->i", rho, rho).max()))
        g = np.zeros((self.rows, 3, 6))
        g[:, [0, 1, 2], [0, 1, 2]] = 1.0
        g[:, :, 3:] = -_skew(rho)
        kg = handle_k @ g  # [rows, 3, 6]
        coupling = np.zeros((n, 6))
        coupling[self._handle_dofs] = -kg.reshape(-1, 6)
        response, _ = lapack.dpbtrs(factor, coupling)
        stiffness = np.einsum("rip,riq->pq", g, kg) - coupling.T @ response
        # d(node positions)/d(handle motion) of the linearised step, for predict().
        self._handle_response = np.zeros((self._n, 6))
        self._handle_response[:n] = -response
        self.handle_stiffness = 0.5 * (stiffness + stiffness.T)
        tension = self.handle_tension(handle_points)
        self.handle_wrench = np.concatenate([tension.sum(0), _cross(rho, tension).sum(0)])

    def step_energy(self, x: np.ndarray, start: np.ndarray, handle_points: np.ndarray, dt: float) -> float:
        """Energy whose minimiser is the backward Euler step from ``start``: springs, hooks,
        surface penalty and gravity at ``x``, plus the drag term ``c / (2 dt) |x - start|^2``."""
        p = self.params
        a, b = self.link_nodes.T
        tension, _, _ = self._springs(x[b] - x[a], self.rest_lengths, p.link_stiffness)
        h_tension, _, _ = self._springs(x[self.handle_nodes] - handle_points, self.handle_rest_lengths,
                                        p.link_stiffness, tension_only=False)
        hooked = self.attached
        hook_stretch = x[hooked] - self.anchors[hooked]
        depth = np.einsum("ij,ij->i", x - self.surface_points, self.normals)
        moved = x - start
        return self._energy(tension, h_tension, hook_stretch, depth, x, 0.5 * p.drag / dt * np.einsum("ij,ij->", moved, moved))

    def _energy(self, tension, h_tension, hook_stretch, depth, x, drag_energy: float) -> float:
        p = self.params
        penetration = np.minimum(depth, 0.0)
        return float(0.5 * (tension @ tension + h_tension @ h_tension) / p.link_stiffness
                     + 0.5 * p.hook_stiffness * np.einsum("ij,ij->", hook_stretch, hook_stretch)
                     + 0.5 * p.surface_stiffness * penetration @ penetration
                     + p.node_mass * p.gravity * x[:, 2].sum() + drag_energy)

    def predict(self, handle_motion: np.ndarray) -> None:
        """Moves the nodes by the linear response to a rigid handle motion (translation, rotation
        vector) since the last step: the state the coupling force assumed, and the starting point
        that keeps the next step's correction small.

        No node is moved further than the handle's attachment points moved: a strip pulled along
        by its handle cannot outrun it, but the linearisation of a nearly slack flap can (measured:
        10.7 mm of predicted node motion for a 2.6 mm handle move, which snapped the flap taut
        with a 210 N spike and cost the grasp)."""
        moves = (self._handle_response @ handle_motion).reshape(-1, 3)
        reach = np.linalg.norm(handle_motion[:3]) + np.linalg.norm(handle_motion[3:]) * self._handle_lever
        largest = np.sqrt(np.einsum("ij,ij->i", moves, moves).max())
        if largest > reach:
            moves *= reach / largest
        self.positions = self.positions + moves

    def _active_dofs(self) -> int:
        window = self.params.window_columns
        if window <= 0:
            return self._n
        attached_columns = np.flatnonzero(self.attached.reshape(self.columns, self.rows).any(1))
        first = attached_columns[0] if attached_columns.size else self.columns
        return 3 * self.rows * min(self.columns, first + window)

    def handle_tension(self, handle_points: np.ndarray) -> np.ndarray:
        """[rows, 3] force that each handle link exerts on the handle (toward the strip)."""
        tension, unit, _ = self._springs(self.positions[self.handle_nodes] - handle_points,
                                         self.handle_rest_lengths, self.params.link_stiffness, tension_only=False)
        return tension[:, None] * unit

    def break_hooks(self) -> np.ndarray:
        """Breaks, for good, every attached hook stretched past its strength; returns their indices.

        Hooks are weak against a pull off the surface and strong in shear (as velcro is): a hook
        breaks once its displacement leaves the ellipsoid with semi-axis ``hook_break_length`` along
        the normal and ``hook_shear_break_length`` in the surface plane.
        """
        p = self.params
        displacement = self.positions - self.anchors
        normal = np.einsum("ij,ij->i", displacement, self.normals)
        shear2 = np.square(displacement).sum(1) - normal ** 2
        load = (np.maximum(normal, 0.0) / p.hook_break_length) ** 2 + shear2 / p.hook_shear_break_length ** 2
        newly = self.attached & (load > 1.0)
        self.attached &= ~newly
        return np.flatnonzero(newly)

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.positions).all())


def _skew(v: np.ndarray) -> np.ndarray:
    """[..., 3, 3] cross-product matrices of [..., 3] vectors."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product (numpy's np.cross is slow on small arrays)."""
    return np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                     u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                     u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], 1)
