"""The strip step as it was first written, in vectorised numpy: the reference that the compiled
kernels (``velcro_rl/envs/strip_kernels.py``) are checked against. Every piece is its own numpy code
(the linearised solve, the line search's step energy, the hook damage and breaks); it shares only
the data layout with :class:`Strip`. Not used by the library."""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from velcro_rl.envs.strip import Strip
from velcro_rl.envs.strip_kernels import TAUT_TENSION


class ReferenceStrip(Strip):
    """A :class:`Strip` whose :meth:`step` is the numpy/LAPACK implementation."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._build_scatter_indices()

    def step_energy(self, x, start, handle_points, dt) -> float:
        """The step energy in numpy (the line search's objective; independent of the compiled kernel):
        tension-only links and handle links, hooks (shear stiffness in every direction plus the extra
        normal stiffness, scaled by the share still engaged), the surface penalty, gravity and drag."""
        p = self.params
        x = np.asarray(x, float)

        def springs(delta, rest, k):
            stretch = np.maximum(np.linalg.norm(delta, axis=1) - rest, 0.0)
            return 0.5 * k * float(np.sum(stretch * stretch))

        e = springs(x[self._link_b] - x[self._link_a], self.rest_lengths, p.link_stiffness)
        e += springs(x[self.handle_nodes] - np.asarray(handle_points, float), self.handle_rest_lengths,
                     p.link_stiffness)
        intact = np.where(self.attached, 1.0 - self.damage, 0.0)
        offset = x - self.anchors
        normal = np.einsum("ij,ij->i", offset, self.normals)
        folded = np.maximum(np.einsum("ij,ij->i", offset, self.fold), 0.0)  # zero unless fold_opening
        e += 0.5 * float(np.sum(intact * (self._hook_shear_stiffness * np.sum(offset * offset, axis=1)
                                          + (p.hook_stiffness - self._hook_shear_stiffness)
                                          * (normal * normal + folded * folded))))
        depth = np.einsum("ij,ij->i", x - self.surface_points, self.normals)
        e += 0.5 * p.surface_stiffness * float(np.sum(np.minimum(depth, 0.0) ** 2))
        e += p.node_mass * p.gravity * float(np.sum(x[:, 2]))
        e += 0.5 * (p.drag / dt) * float(np.sum((x - np.asarray(start, float)) ** 2))
        return e

    def break_hooks(self) -> np.ndarray:
        """Hook damage and breaks in numpy: the strength ellipsoid ``lam``, linear softening from
        ``hook_damage_onset`` (never healing), detached at ``lam >= 1``."""
        p = self.params
        offset = self.positions - self.anchors
        normal = np.einsum("ij,ij->i", offset, self.normals)
        folded = np.maximum(np.einsum("ij,ij->i", offset, self.fold), 0.0)  # a folded front opens in peel
        shear2 = np.maximum(np.sum(offset * offset, axis=1) - normal * normal - folded * folded, 0.0)
        lam = np.sqrt((np.maximum(normal, 0.0) ** 2 + folded * folded) / p.hook_break_length ** 2
                      + shear2 / p.hook_shear_break_length ** 2)
        broken = np.flatnonzero(self.attached & (lam >= 1.0))
        softening = self.attached & (lam < 1.0) & (lam > p.hook_damage_onset)
        if p.hook_damage_onset < 1.0:
            self.damage[softening] = np.maximum(self.damage[softening],
                                                (lam[softening] - p.hook_damage_onset) / (1.0 - p.hook_damage_onset))
        self.attached[broken] = False
        self.damage[broken] = 1.0
        return broken.astype(np.int64)

    def solve_once(self, handle_points, handle_centre, dt):
        self._step(np.asarray(handle_points, float), np.asarray(handle_centre, float), dt)
        return self.finite

    def _active_dofs(self) -> int:
        window = self.params.window_columns
        if window <= 0:
            return self._n
        attached_columns = np.flatnonzero(self.attached.reshape(self.columns, self.rows).any(1))
        first = attached_columns[0] if attached_columns.size else self.columns
        return 3 * self.rows * min(self.columns, first + window)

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
        # The handle's links are fabric too: tension-only.
        h_tension, h_unit, h_length = self._springs(x[self.handle_nodes] - handle_points,
                                                    self.handle_rest_lengths, p.link_stiffness)
        force[self.handle_nodes] -= h_tension[:, None] * h_unit
        # Hooks: hook_shear_stiffness in every direction plus the difference along the normal, both
        # scaled by the share of the node's hooks still engaged.
        intact = np.where(self.attached, 1.0 - self.damage, 0.0)
        hook_stretch = x - self.anchors
        stretch_normal = np.einsum("ij,ij->i", hook_stretch, self.normals)
        shear_k, normal_k = self._hook_shear_stiffness, p.hook_stiffness
        folded = np.maximum(np.einsum("ij,ij->i", hook_stretch, self.fold), 0.0)  # fronts folded back, pushed
        folding = folded > 0.0
        force -= intact[:, None] * (shear_k * hook_stretch + (normal_k - shear_k)
                                    * (stretch_normal[:, None] * self.normals + folded[:, None] * self.fold))
        depth = np.einsum("ij,ij->i", x - self.surface_points, self.normals)
        below = np.flatnonzero(depth < 0)
        force[below] -= p.surface_stiffness * depth[below, None] * self.normals[below]

        # Matrix c/dt + H in upper banded storage. A linearised step ignores slack links and nodes
        # above the surface, and could overstretch the ones or push the others through it; so the
        # step is re-solved with such links counted taut and such nodes held at the surface (an
        # active-set iteration, rarely more than one pass). Both are conservative: they only add
        # stiffness, never force.
        r, c = self._upper_r, self._upper_c
        h_active = h_tension > TAUT_TENSION
        diagonal = np.full(self._n, p.drag / dt)
        diagonal += np.repeat(intact * shear_k, 3)
        n = self._active_dofs()
        active = tension > TAUT_TENSION
        on_surface = depth < 0
        for _ in range(4):
            taut = np.flatnonzero(active)
            link_k = self._spring_blocks(tension[taut], unit[taut], length[taut], p.link_stiffness)
            values = np.concatenate([link_k[:, r, c], link_k[:, r, c], -link_k.reshape(-1, 9)], 1).ravel()
            band = np.bincount(self._link_index[taut].ravel(), weights=values, minlength=self._band_size).astype(float)
            node_blocks = np.zeros((n_nodes, 3, 3))
            handle_k = self._spring_blocks(h_tension, h_unit, h_length, p.link_stiffness) * h_active[:, None, None]
            node_blocks[self.handle_nodes] += handle_k
            normals_on = self.normals[on_surface]
            node_blocks[on_surface] += p.surface_stiffness * normals_on[:, :, None] * normals_on[:, None, :]
            node_blocks += (intact * (normal_k - shear_k))[:, None, None] * self.normals[:, :, None] * self.normals[:, None, :]
            node_blocks += (intact * (normal_k - shear_k) * folding)[:, None, None] * self.fold[:, :, None] * self.fold[:, None, :]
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
            h_new = positions[self.handle_nodes] - handle_points
            h_over = ~h_active & (np.sqrt(np.einsum("ij,ij->i", h_new, h_new))
                                  > self.handle_rest_lengths + self._slack_tolerance)
            if not (overstretched.any() or through.any() or h_over.any()):
                break
            h_active |= h_over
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
            energy0 = self.step_energy(x, x, handle_points, np.inf)  # no drag term at the start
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
        h_tension, h_unit, _ = self._springs(self.positions[self.handle_nodes] - handle_points,
                                             self.handle_rest_lengths, p.link_stiffness)
        tension = h_tension[:, None] * h_unit
        self.handle_wrench = np.concatenate([tension.sum(0), _cross(rho, tension).sum(0)])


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
