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
compression: fabric buckles), the hooks (springs to the anchors while attached: ``hook_stiffness``
along the surface normal, ``hook_shear_stiffness`` in the surface plane, isotropic by default), the
links from the first column to the handle, and a one-sided penalty that keeps nodes above the
surface. ``c`` is a small drag (relaxation time ``c / k_hook`` of tens of microseconds), so the strip is in
quasi-static equilibrium at every step. Each step is one linearly implicit (backward) Euler step,
``(c / dt + H) dx = -grad E + m g``, with the positive semi-definite part of the Hessian ``H``: a
banded system (nodes ordered column by column) solved by a banded Cholesky factorisation, which is
stable at any timestep. The arithmetic lives in ``strip_kernels.py``, compiled with numba: with numpy
a step cost ~0.6 ms of array-call overhead for a few hundred unknowns.

The handle, gripper, fingers and their contacts stay in MuJoCo. The handle links appear on both
sides with the same stiffness: here with the handle's attachment points held fixed, and in MuJoCo as
the handle's rigid-body coupling (``handle_wrench``, ``handle_stiffness``), so forces are equal and
opposite.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from velcro_rl.envs import strip_hooks
from velcro_rl.envs import strip_kernels as kernels


@dataclasses.dataclass(frozen=True)
class StripParams:
    """Physical parameters of the strip (SI units)."""

    link_stiffness: float = 2.0e4
    hook_stiffness: float = 400.0
    hook_shear_stiffness: float | None = None
    """Stiffness of a hook against displacement in the surface plane; None: ``hook_stiffness``."""
    hook_break_length: float = 0.01
    hook_shear_break_length: float = 0.05
    hook_damage_onset: float = 1.0
    """Share of the break displacement at which a node's hooks start to let go (a linear softening
    to nothing at the break displacement, see ``break_hooks``); 1: all at once."""
    fold_opening: bool = False
    """At the peel front, a push of the front toward the attached part (a flap folded back over it)
    opens the front's hooks (``hook_stiffness``, ``hook_break_length``) instead of shearing them.
    The membrane has no fold of its own: folded back at 180 degrees its pull on the front lies in the
    surface plane. A real tape's fold levers its front off the surface, and its fabric cannot push
    the attached part ahead, so the front's hooks open in peel (docs/simulator.md, the peel test)."""
    surface_stiffness: float = 2.0e4
    node_mass: float = 0.04 / 216
    drag: float = 0.01
    gravity: float = 9.81
    newton_iterations: int = 8
    """Most linearised solves per strip step. One solve is exact for a strip that stays in the same
    state; a stiff (near-inextensible) strip whose links go taut or slack, or whose hooks just let
    go, needs a few to reach equilibrium, and a single solve left the handle links wrongly stretched
    (measured: a 25 kN spike on the handle from a 60 N peel, docs/simulator.md)."""
    wrench_tolerance: float = 0.05
    """N: the solves stop once the force on the handle changes by less than this between two."""
    chord_confirm: bool = False
    """Confirm that a step has settled with a chord step (the next solve taken with the last solve's
    factor: a forces pass and one banded solve) instead of a full solve (assembly, factorisation and
    solve), wherever the chord step is the one a full solve's first pass would take (the same active
    set, no line search). Most strip steps settle after one solve: in GeomGreedy peels a chord step
    ends 93 % of them, and full solves per step fall from 2.4 to 1.3. The result differs from the
    full rule's by about one settled solve (the handle's force by 0.12 N at the 99th percentile;
    tests/test_envs.py). Off by default: it is a change of the physics at the tolerance's level, and
    the simulator's figures have not been rerun with it (docs/simulator.md, "The chord rule")."""
    window_columns: int = 12
    """Attached columns beyond the first attached one that are solved for; the rest stay at their
    anchors (a hook's load decays over ~sqrt(link_stiffness / hook_stiffness) columns, 3.5 by
    default, so 12 columns leave their displacement well under 1 %). 0 solves every column."""

    def __post_init__(self):
        if not (isinstance(self.newton_iterations, int) and self.newton_iterations >= 1):
            raise ValueError(f"StripParams.newton_iterations must be an integer of at least 1 (linearised solves "
                             f"per strip step), got {self.newton_iterations!r}")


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
        self._hook_shear_stiffness = (params.hook_stiffness if params.hook_shear_stiffness is None
                                      else float(params.hook_shear_stiffness))
        self.columns, self.rows = anchors.shape[:2]
        self.num_nodes = self.columns * self.rows
        self._n = 3 * self.num_nodes
        self._kd = 3 * self.rows + 2  # half bandwidth: a node couples to the next column's node
        # Node index = column * rows + row.
        idx = np.arange(self.num_nodes).reshape(self.columns, self.rows)
        along = np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)
        across = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1)
        self.link_nodes = np.concatenate([along, across])  # [L, 2], first < second
        self._link_a, self._link_b = (np.ascontiguousarray(i) for i in self.link_nodes.T)
        self.handle_nodes = idx[0].copy()
        self._slack_tolerance = 1e-4  # m: how far a step may stretch a link it treated as slack
        self._max_node_step = 0.02  # m: trust region of one step
        self._line_search_steps = 8
        self._line_search_above = 0.002  # m: steps whose largest node move is below this skip it
        self._band = np.zeros((self._n, self._kd + 1))  # scratch for the banded matrix and its factor
        self._scratch_positions = np.zeros((self.num_nodes, 3))  # the Newton loop's second buffer
        self.set_rest(anchors, normals, surface_points, handle_points)

    # ----------------------------------------------------------------------------------------------
    def set_rest(self, anchors, normals, surface_points, handle_points) -> None:
        """Moves the strip to a new geometry: rest pose, rest lengths, all hooks attached."""
        self.anchors = np.asarray(anchors, float).reshape(-1, 3).copy()
        self.normals = np.asarray(normals, float).reshape(-1, 3).copy()
        self.surface_points = np.asarray(surface_points, float).reshape(-1, 3).copy()
        a, b = self.link_nodes.T
        self.rest_lengths = np.linalg.norm(self.anchors[b] - self.anchors[a], axis=1)
        # Unit tangent at each anchor along the strip, toward the far end (the attached part).
        grid = self.anchors.reshape(self.columns, self.rows, 3)
        along = np.gradient(grid, axis=0).reshape(-1, 3)
        along -= np.einsum("ij,ij->i", along, self.normals)[:, None] * self.normals
        self._along = np.ascontiguousarray(along / np.linalg.norm(along, axis=1, keepdims=True))
        self.handle_rest_lengths = np.linalg.norm(self.anchors[self.handle_nodes] - handle_points, axis=1)
        self.reset()

    def reset(self) -> None:
        """All hooks attached, nodes at their anchors."""
        self.positions = self.anchors.copy()
        self.attached = np.ones(self.num_nodes, bool)
        self.damage = np.zeros(self.num_nodes)  # share of each node's hooks already let go
        self.fold = np.zeros((self.num_nodes, 3))  # fold tangent of each folded front node (zero elsewhere)
        self._handle_response = np.zeros((self._n, 6))  # d(node coordinates)/d(handle motion)
        self._handle_lever = 0.0
        self.last_passes = 0  # active-set passes of the last solve (a diagnostic)
        self.last_iterations = 0  # full linearised solves of the last step (a diagnostic)
        self.last_chorded = False  # whether a chord step confirmed the last step (a diagnostic)

    # ----------------------------------------------------------------------------------------------
    def step(self, handle_points: np.ndarray, handle_centre: np.ndarray, dt: float) -> None:
        """Advances the strip by ``dt`` with the handle's attachment points held at ``handle_points``:
        up to ``newton_iterations`` linearised solves (:meth:`solve_once`'s, each from where the last
        one ended), until the force on the handle changes by less than ``wrench_tolerance``; with
        ``chord_confirm`` a chord step may confirm it instead of a last full solve.
        :attr:`last_iterations` says how many full solves it took, :attr:`last_chorded` whether a
        chord step ended it.

        One compiled call (``strip_kernels.strip_newton``): the same arithmetic as calling
        :meth:`solve_once` in that loop, without its Python calls, and only the last solve condenses
        the handle's coupling. If a solve diverges, the positions become NaN (the coupling is left as
        the last strip step's; the physics flags the episode as diverged and zeroes it)."""
        handle_points = np.ascontiguousarray(handle_points, float)
        handle_centre = np.ascontiguousarray(handle_centre, float)
        self._update_fold(handle_points)
        positions = np.empty_like(self.positions)
        stiffness, wrench = np.empty((6, 6)), np.empty(6)
        passes, solves, chorded = kernels.strip_newton(
            *self._solve_inputs(handle_points, handle_centre, dt), self.params.newton_iterations,
            self.params.wrench_tolerance, self.params.chord_confirm, positions, self._handle_response, stiffness,
            wrench, self._band, self._scratch_positions)
        self.last_iterations = solves
        self.last_chorded = chorded
        if passes == kernels.SINGULAR:
            self.positions = np.full_like(self.positions, np.nan)
            return
        self._accept(positions, passes, handle_points, handle_centre, stiffness, wrench)

    def solve_once(self, handle_points: np.ndarray, handle_centre: np.ndarray, dt: float) -> bool:
        """One linearly implicit Euler step of the strip; False if it diverged (see below).

        One linearly implicit Euler step, re-solved with links it overstretched counted taut and
        nodes it pushed through the surface held on it; then a trust region (no node moves more than
        2 cm) and, for node moves over 2 mm, a backtracking line search on :meth:`step_energy`.
        The step minimises that energy, which is convex (every spring is tension-only), so the solve
        gives a descent direction; the line search keeps a bad linearisation (just after hooks let
        go) from throwing a nearly slack flap, which would otherwise snap taut with a spurious force
        spike.

        Also refreshes the handle coupling: :attr:`handle_wrench` (force and torque about
        ``handle_centre`` that the strip exerts on the handle now) and :attr:`handle_stiffness`, the
        6x6 stiffness of that wrench against a small rigid motion of the handle (translation, rotation
        vector) within the next ``dt``. The physics applies ``wrench - stiffness @ motion`` to the
        handle at every MuJoCo step in between, which keeps the strip-handle coupling stable at
        MuJoCo's timestep while the strip itself is solved less often.

        If the step's matrix is not positive definite (a non-finite state), the positions become NaN
        and the coupling is left as it was: the physics flags the episode as diverged.
        """
        positions = np.empty_like(self.positions)
        stiffness, wrench = np.empty((6, 6)), np.empty(6)
        passes, _, _ = kernels.strip_newton(*self._solve_inputs(handle_points, handle_centre, dt), 1, 0.0, False,
                                            positions, self._handle_response, stiffness, wrench, self._band,
                                            self._scratch_positions)
        if passes == kernels.SINGULAR:
            self.positions = np.full_like(self.positions, np.nan)
            return False
        self._accept(positions, passes, handle_points, handle_centre, stiffness, wrench)
        return True

    def _solve_inputs(self, handle_points: np.ndarray, handle_centre: np.ndarray, dt: float) -> tuple:
        """The leading arguments of the compiled step (``strip_newton``): the state,
        the handle's points and the physical and numerical parameters, in their order."""
        p = self.params
        return (self.positions, p.window_columns, dt, self._link_a, self._link_b, self.rest_lengths,
                self.handle_nodes, handle_points, handle_centre, self.handle_rest_lengths, self.attached, self.damage,
                self.anchors, self.surface_points, self.normals, self.fold, p.link_stiffness, p.hook_stiffness,
                self._hook_shear_stiffness, p.surface_stiffness, p.node_mass * p.gravity, p.drag,
                self._slack_tolerance, self._max_node_step, self._line_search_above, self._line_search_steps)

    def _accept(self, positions, passes, handle_points, handle_centre, stiffness, wrench) -> None:
        """Takes a solve's result as the strip's state and its handle coupling."""
        self.positions = positions
        self.last_passes = passes
        self._handle_lever = kernels.handle_lever(handle_points, handle_centre)
        self.handle_stiffness = stiffness
        self.handle_wrench = wrench

    def step_energy(self, x: np.ndarray, start: np.ndarray, handle_points: np.ndarray, dt: float) -> float:
        """Energy whose minimiser is the backward Euler step from ``start``: springs, hooks,
        surface penalty and gravity at ``x``, plus the drag term ``c / (2 dt) |x - start|^2``."""
        p = self.params
        return float(kernels.step_energy(
            np.ascontiguousarray(x, float), np.ascontiguousarray(start, float), p.drag / dt, self._link_a,
            self._link_b, self.rest_lengths, self.handle_nodes, np.ascontiguousarray(handle_points, float),
            self.handle_rest_lengths, self.attached, self.damage, self.anchors, self.surface_points, self.normals,
            self.fold, p.link_stiffness, p.hook_stiffness, self._hook_shear_stiffness, p.surface_stiffness,
            p.node_mass * p.gravity))

    def predict(self, handle_motion: np.ndarray) -> None:
        """Moves the nodes by the linear response to a rigid handle motion (translation, rotation
        vector) since the last step: the state the coupling force assumed, and the starting point
        that keeps the next step's correction small.

        No node is moved further than the handle's attachment points moved: a strip pulled along
        by its handle cannot outrun it, but the linearisation of a nearly slack flap can (measured:
        10.7 mm of predicted node motion for a 2.6 mm handle move, which snapped the flap taut
        with a 210 N spike and cost the grasp)."""
        kernels.predict(self.positions, self._handle_response, np.ascontiguousarray(handle_motion, float),
                        self._handle_lever)

    def break_hooks(self) -> np.ndarray:
        """Advances the hooks' damage and breaks, for good, every node whose hooks have all let go;
        returns their indices.

        Hooks are weak against a pull off the surface and strong in shear (as velcro is): a node's
        hooks are gone once its displacement leaves the ellipsoid with semi-axis
        ``hook_break_length`` along the normal and ``hook_shear_break_length`` in the surface plane.
        Each node stands for the many hook-and-loop engagements of its 2 x 2 cm of tape, which let go
        one after another: past ``hook_damage_onset`` of the way to the ellipsoid its stiffness falls
        linearly to zero (:attr:`damage`, a cohesive-zone softening), so the peel front advances
        smoothly rather than a column at a time.
        """
        p = self.params
        broken = np.empty(self.num_nodes, np.int64)
        count = strip_hooks.break_hooks(self.positions, self.anchors, self.normals, self.fold, self.attached, self.damage,
                                    p.hook_break_length, p.hook_shear_break_length, p.hook_damage_onset, broken)
        return broken[:count]

    def _update_fold(self, handle_points: np.ndarray) -> None:
        """With ``fold_opening``, marks each front node (attached, its neighbour toward the handle let
        go) where the flap folds back over the attached part (the flap's first link leans toward the
        attached part: a peel angle over 90 degrees) with the strip's tangent there. Taken once per
        strip step, from the positions it starts from."""
        if self.params.fold_opening:
            strip_hooks.mark_folded_fronts(self.positions, self.attached, self._along, handle_points, self.rows, self.fold)

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.positions).all())

