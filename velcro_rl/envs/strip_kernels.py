"""Compiled kernels of the strip integrator (``strip.py``), written as plain loops for numba.

Why compiled: a strip step works on a few hundred unknowns, so with numpy its cost is the ~60 array
calls it takes (about 0.56 ms), not arithmetic. The same step as loops compiled by numba takes
about 0.10 ms (measured side by side, docs/simulator.md). Everything here is a pure function of arrays and floats; :class:`velcro_rl.envs.strip.Strip`
owns the state and documents the physics.

Layouts:
  * node ``i`` has dofs ``3 i .. 3 i + 2``; nodes are ordered column by column, so the step's matrix
    is banded with half bandwidth ``kd = 3 * rows + 2``;
  * a symmetric banded matrix is stored by rows of its lower triangle (:mod:`velcro_rl.envs.banded`,
    which holds the factorisation and the solves).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from velcro_rl.envs.banded import JIT as _JIT
from velcro_rl.envs.banded import banded_cholesky, banded_solve, banded_solve6

# A link counts as taut (its stiffness enters the step's matrix) above this tension. A link at its
# rest length is slack up to rounding, and its last bit must not decide the active set: it does not
# move the step, but it shifts the handle's coupling stiffness by up to ~1 % (measured). 1e-8 N is a
# stretch of 5e-13 m.
TAUT_TENSION = 1e-8

SINGULAR = 0
"""strip_newton's result when the step's matrix was not positive definite (a non-finite state): the
caller flags divergence. Otherwise it returns how many active-set passes the step took (1-4)."""


# ------------------------------------------------------------------------------------ springs
@njit(**_JIT)
def _spring(dx, dy, dz, rest, stiffness, tension_only):
    """Tension, unit vector and length of a spring along (dx, dy, dz)."""
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv = 1.0 / max(length, 1e-12)
    tension = stiffness * (length - rest)
    if tension_only and tension < 0.0:
        tension = 0.0
    return tension, dx * inv, dy * inv, dz * inv, length


@njit(inline="always", **_JIT)
def _spring_block_entry(tension, length, stiffness, u_r, u_c, diagonal):
    """Entry (r, c) of a spring's positive semi-definite stiffness block ``(k - g) u u^T + g I``,
    ``g = max(tension, 0) / length`` its geometric stiffness."""
    geometric = max(tension, 0.0) / max(length, 1e-12)
    return (stiffness - geometric) * u_r * u_c + (geometric if diagonal else 0.0)


@njit(**_JIT)
def _add_spring_block(band, kd, p, q, tension, ux, uy, uz, length, stiffness, sign_pq):
    """Adds a spring's positive semi-definite stiffness block ``K`` between nodes ``p`` and ``q``:
    ``+K`` on both diagonal blocks and ``sign_pq * K`` on the off-diagonal one (``q < 0``: a spring
    to a fixed point, diagonal only)."""
    u = (ux, uy, uz)
    for r in range(3):
        for c in range(3):
            value = _spring_block_entry(tension, length, stiffness, u[r], u[c], r == c)
            if c <= r:
                band[3 * p + r, 3 * p + c - 3 * p - r + kd] += value
                if q >= 0:
                    band[3 * q + r, 3 * q + c - 3 * q - r + kd] += value
            if q >= 0:  # lower triangle: row in the later node
                hi, lo = (q, p) if q > p else (p, q)
                band[3 * hi + r, 3 * lo + c - 3 * hi - r + kd] += sign_pq * value


# ------------------------------------------------------------------------------------ the step
@njit(**_JIT)
def step_energy(x, start, drag_over_dt, link_a, link_b, rest, handle_nodes, handle_points, handle_rest,
                attached, damage, anchors, surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k,
                weight):
    """Energy whose minimiser is the backward Euler step from ``start`` (see ``Strip.step_energy``).
    ``fold`` [N, 3]: at a folded front node, the unit tangent toward the attached part (zero elsewhere)."""
    e = 0.0
    for s in range(link_a.size):
        a, b = link_a[s], link_b[s]
        t, _, _, _, _ = _spring(x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2], rest[s], link_k, True)
        e += 0.5 * t * t / link_k
    for r in range(handle_nodes.size):
        i = handle_nodes[r]
        t, _, _, _, _ = _spring(x[i, 0] - handle_points[r, 0], x[i, 1] - handle_points[r, 1],
                                x[i, 2] - handle_points[r, 2], handle_rest[r], link_k, True)
        e += 0.5 * t * t / link_k
    for i in range(x.shape[0]):
        depth = 0.0
        stretch_normal = 0.0
        folded = 0.0
        intact = (1.0 - damage[i]) if attached[i] else 0.0  # share of the node's hooks still engaged
        for c in range(3):
            depth += (x[i, c] - surface_points[i, c]) * normals[i, c]
            if attached[i]:
                e += 0.5 * intact * hook_shear_k * (x[i, c] - anchors[i, c]) ** 2
                stretch_normal += (x[i, c] - anchors[i, c]) * normals[i, c]
                folded += (x[i, c] - anchors[i, c]) * fold[i, c]
            e += 0.5 * drag_over_dt * (x[i, c] - start[i, c]) ** 2
        if attached[i]:  # hooks: hook_shear_k in every direction, hook_k along the normal
            e += 0.5 * intact * (hook_k - hook_shear_k) * stretch_normal * stretch_normal
            if folded > 0.0:  # and along a front's fold (see strip_newton)
                e += 0.5 * intact * (hook_k - hook_shear_k) * folded * folded
        if depth < 0.0:
            e += 0.5 * surface_k * depth * depth
        e += weight * x[i, 2]
    return e


@njit(**_JIT)
def solved_dofs(attached, rows, window_columns):
    """Unknowns a step solves for: the peeled columns plus ``window_columns`` attached ones (all of
    them if ``window_columns`` <= 0); the nodes beyond stay at their anchors."""
    ndof = 3 * attached.size
    if window_columns <= 0:
        return ndof
    first = attached.size // rows  # first column with a hook attached
    for i in range(attached.size):
        if attached[i]:
            first = i // rows
            break
    return min(ndof, 3 * rows * (first + window_columns))


@njit(**_JIT)
def _strip_forces(x, link_a, link_b, rest, handle_nodes, handle_points, handle_rest, attached, damage, anchors,
                  surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k, weight, force, tension, unit,
                  length, h_tension, h_unit, h_length, depth, folding):
    """Forces on the nodes at ``x`` (``force`` [3N]: links and handle links, tension-only as fabric
    buckles; hooks; the surface penalty; gravity) and the state they were taken in: the links' and
    handle links' tension, unit vector and length, each node's depth along its normal, and the
    front nodes pushed toward the attached part (``folding``)."""
    nodes = x.shape[0]
    links = link_a.size
    rows = handle_nodes.size
    force[:] = 0.0
    for s in range(links):
        a, b = link_a[s], link_b[s]
        t, ux, uy, uz, ln = _spring(x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2], rest[s], link_k, True)
        tension[s], length[s] = t, ln
        unit[s, 0], unit[s, 1], unit[s, 2] = ux, uy, uz
        for c in range(3):
            force[3 * a + c] += t * unit[s, c]
            force[3 * b + c] -= t * unit[s, c]
    for r in range(rows):
        i = handle_nodes[r]
        t, ux, uy, uz, ln = _spring(x[i, 0] - handle_points[r, 0], x[i, 1] - handle_points[r, 1],
                                    x[i, 2] - handle_points[r, 2], handle_rest[r], link_k, True)
        h_tension[r], h_length[r] = t, ln
        h_unit[r, 0], h_unit[r, 1], h_unit[r, 2] = ux, uy, uz
        for c in range(3):
            force[3 * i + c] -= t * h_unit[r, c]
    for i in range(nodes):
        force[3 * i + 2] -= weight
        d = 0.0
        for c in range(3):
            d += (x[i, c] - surface_points[i, c]) * normals[i, c]
        depth[i] = d
        stretch_normal = 0.0
        folded = 0.0
        intact = (1.0 - damage[i]) if attached[i] else 0.0
        if attached[i]:
            for c in range(3):
                stretch_normal += (x[i, c] - anchors[i, c]) * normals[i, c]
                folded += (x[i, c] - anchors[i, c]) * fold[i, c]
        folding[i] = folded > 0.0
        if not folding[i]:
            folded = 0.0
        for c in range(3):
            if attached[i]:
                force[3 * i + c] -= intact * (hook_shear_k * (x[i, c] - anchors[i, c])
                                              + (hook_k - hook_shear_k) * (stretch_normal * normals[i, c]
                                                                           + folded * fold[i, c]))
            if d < 0.0:
                force[3 * i + c] -= surface_k * d * normals[i, c]


@njit(**_JIT)
def _active_set_grows(positions, link_a, link_b, rest, handle_nodes, handle_points, handle_rest, surface_points,
                      normals, link_k, slack_tolerance, taut, handle_taut, on_surface, grow):
    """Whether ``positions`` overstretch a link or handle link counted slack (by more than
    ``slack_tolerance``) or push a node not held on the surface through it (as deep). With ``grow``,
    every such one joins its active set (``taut``, ``handle_taut``, ``on_surface``); without, the
    sets are left as they are and the answer comes at the first one."""
    grows = False
    for s in range(link_a.size):
        if not taut[s]:
            a, b = link_a[s], link_b[s]
            _, _, _, _, ln = _spring(positions[b, 0] - positions[a, 0], positions[b, 1] - positions[a, 1],
                                     positions[b, 2] - positions[a, 2], rest[s], link_k, True)
            if ln > rest[s] + slack_tolerance:
                if not grow:
                    return True
                taut[s] = True
                grows = True
    for r in range(handle_nodes.size):
        if not handle_taut[r]:
            i = handle_nodes[r]
            _, _, _, _, ln = _spring(positions[i, 0] - handle_points[r, 0], positions[i, 1] - handle_points[r, 1],
                                     positions[i, 2] - handle_points[r, 2], handle_rest[r], link_k, True)
            if ln > handle_rest[r] + slack_tolerance:
                if not grow:
                    return True
                handle_taut[r] = True
                grows = True
    for i in range(positions.shape[0]):
        if not on_surface[i]:
            d = 0.0
            for c in range(3):
                d += (positions[i, c] - surface_points[i, c]) * normals[i, c]
            if d < -slack_tolerance:
                if not grow:
                    return True
                on_surface[i] = True
                grows = True
    return grows


@njit(**_JIT)
def _linearised_solve(x, n, dt, link_a, link_b, rest, handle_nodes, handle_points, handle_rest, attached, damage,
                      anchors, surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k, weight, drag,
                      slack_tolerance, max_node_step, line_search_above, line_search_steps, out_positions, band,
                      h_tension, h_unit, h_length, h_factored, factored_links, factored_surface, factored_folding):
    """One linearised solve of :func:`strip_newton` for the leading ``n`` dofs,
    with its active set, trust region and line search. Leaves ``band`` holding the factor of the
    last pass and the handle links' state at ``x`` in ``h_tension`` / ``h_unit`` / ``h_length``
    (``h_factored``: those counted taut in that factor), which :func:`_condense_handle` needs, and
    the rest of that factor's active set (``factored_links`` taut, ``factored_surface`` held on the
    surface, ``factored_folding`` folded fronts), which :func:`_chord_step` checks against.
    Returns the number of active-set passes, or SINGULAR."""
    nodes = x.shape[0]
    ndof = 3 * nodes
    kd = band.shape[1] - 1
    links = link_a.size
    rows = handle_nodes.size
    drag_over_dt = drag / dt

    force = np.empty(ndof)
    tension = np.empty(links)
    unit = np.empty((links, 3))
    length = np.empty(links)
    depth = np.empty(nodes)
    folding = factored_folding  # front nodes pushed toward the attached part at x (kept for the chord step)
    _strip_forces(x, link_a, link_b, rest, handle_nodes, handle_points, handle_rest, attached, damage, anchors,
                  surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k, weight, force, tension, unit,
                  length, h_tension, h_unit, h_length, depth, folding)

    # Matrix c/dt + H (positive semi-definite part of the Hessian), re-solved with links the step
    # overstretched counted taut and nodes it pushed through the surface held on it (an active-set
    # iteration, rarely more than one pass; both only add stiffness, never force).
    active = tension > TAUT_TENSION
    h_active = h_tension > TAUT_TENSION
    on_surface = depth < 0.0
    delta = np.empty(ndof)
    positions = out_positions
    passes = 0
    for _ in range(4):
        passes += 1
        h_factored[:] = h_active
        factored_links[:] = active
        factored_surface[:] = on_surface
        band[:] = 0.0
        for s in range(links):
            if active[s]:
                _add_spring_block(band, kd, link_a[s], link_b[s], tension[s], unit[s, 0], unit[s, 1], unit[s, 2],
                                  length[s], link_k, -1.0)
        for r in range(rows):
            if h_active[r]:
                _add_spring_block(band, kd, handle_nodes[r], -1, h_tension[r], h_unit[r, 0], h_unit[r, 1],
                                  h_unit[r, 2], h_length[r], link_k, 0.0)
        for i in range(nodes):
            intact = (1.0 - damage[i]) if attached[i] else 0.0
            normal_k = surface_k if on_surface[i] else 0.0
            normal_k += intact * (hook_k - hook_shear_k)
            if normal_k != 0.0:
                for r in range(3):
                    for c in range(r + 1):
                        band[3 * i + r, c - r + kd] += normal_k * normals[i, r] * normals[i, c]
            if folding[i]:  # fold is orthogonal to the normal: the node keeps hook_k > 0 along it
                fold_k = intact * (hook_k - hook_shear_k)
                for r in range(3):
                    for c in range(r + 1):
                        band[3 * i + r, c - r + kd] += fold_k * fold[i, r] * fold[i, c]
            for c in range(3):
                band[3 * i + c, kd] += drag_over_dt + intact * hook_shear_k
        if not banded_cholesky(band, n):
            return SINGULAR
        delta[:n] = force[:n]
        banded_solve(band, delta, n)
        positions[:] = x
        for j in range(n):
            positions[j // 3, j % 3] += delta[j]
        changed = _active_set_grows(positions, link_a, link_b, rest, handle_nodes, handle_points, handle_rest,
                                    surface_points, normals, link_k, slack_tolerance, active, h_active, on_surface,
                                    True)
        if not changed:
            break

    # Trust region and backtracking line search on the (convex) step energy:
    # they keep a bad linearisation, e.g. just after hooks let go, from throwing the strip.
    largest = 0.0
    slope = 0.0
    for j in range(n):
        largest = max(largest, abs(delta[j]))
        slope -= force[j] * delta[j]
    scale = min(1.0, max_node_step / largest) if largest > 0.0 else 1.0
    if largest > line_search_above:
        energy0 = step_energy(x, x, 0.0, link_a, link_b, rest, handle_nodes, handle_points, handle_rest,
                              attached, damage, anchors, surface_points, normals, fold, link_k, hook_k, hook_shear_k,
                              surface_k, weight)
        for _ in range(line_search_steps):
            positions[:] = x
            for j in range(n):
                positions[j // 3, j % 3] += scale * delta[j]
            energy = step_energy(positions, x, drag_over_dt, link_a, link_b, rest, handle_nodes, handle_points,
                                 handle_rest, attached, damage, anchors, surface_points, normals, fold, link_k, hook_k,
                                 hook_shear_k, surface_k, weight)
            if energy <= energy0 + 1e-4 * scale * slope:
                break
            scale *= 0.5
    elif scale < 1.0:
        positions[:] = x
        for j in range(n):
            positions[j // 3, j % 3] += scale * delta[j]
    return passes


@njit(**_JIT)
def _condense_handle(band, n, handle_nodes, handle_points, handle_centre, h_tension, h_unit, h_length, h_factored,
                     link_k, out_response, out_stiffness):
    """The handle's condensed coupling (``out_stiffness`` [6, 6], ``out_response`` [3N, 6]) from the
    factor that :func:`_linearised_solve` left in ``band``."""
    # Condensed coupling of the handle. G_r = [I, -skew(rho_r)] maps a rigid handle motion
    # (translation, rotation vector about handle_centre) to the motion of attachment point r;
    # K_r is the handle link's stiffness block. Eliminating the strip's dofs from the step's system
    # leaves a 6x6 stiffness: sum_r G_r^T K_r G_r - C^T A^-1 C, with C = -K_r G_r at node r's dofs.
    rows = handle_nodes.size
    coupling = out_response  # [3N, 6]: C, then A^-1 C, then the node response -A^-1 C
    coupling[:] = 0.0
    stiffness = np.zeros((6, 6))
    for r in range(rows):
        rho = handle_points[r] - handle_centre
        g = np.zeros((3, 6))
        for c in range(3):
            g[c, c] = 1.0
        g[0, 4], g[0, 5] = rho[2], -rho[1]  # -skew(rho)
        g[1, 3], g[1, 5] = -rho[2], rho[0]
        g[2, 3], g[2, 4] = rho[1], -rho[0]
        kg = np.zeros((3, 6))  # K_r G_r
        for i in range(3):
            for j in range(3):
                # h_factored, not h_active: after the last pass the active set may have grown, and
                # the condensation must match the factor it is solved with.
                k_ij = _spring_block_entry(h_tension[r], h_length[r], link_k, h_unit[r, i], h_unit[r, j],
                                           i == j) if h_factored[r] else 0.0
                for q in range(6):
                    kg[i, q] += k_ij * g[j, q]
        for p in range(6):
            for q in range(6):
                for i in range(3):
                    stiffness[p, q] += g[i, p] * kg[i, q]
        node = handle_nodes[r]
        for c in range(3):
            for q in range(6):
                coupling[3 * node + c, q] = -kg[c, q]
    # C is zero outside the handle nodes' dofs, so C^T A^-1 C needs only those entries of A^-1 C.
    handle_dofs = np.empty(3 * rows, np.int64)
    for r in range(rows):
        for c in range(3):
            handle_dofs[3 * r + c] = 3 * handle_nodes[r] + c
    c_handle = np.empty((6, 3 * rows))
    for q in range(6):
        for j in range(3 * rows):
            c_handle[q, j] = coupling[handle_dofs[j], q]
    banded_solve6(band, coupling, n)
    for p in range(6):
        for q in range(6):
            for j in range(3 * rows):
                stiffness[p, q] -= c_handle[p, j] * coupling[handle_dofs[j], q]
    coupling *= -1.0  # d(node positions)/d(handle motion) of the linearised step
    for i in range(6):
        for j in range(6):
            out_stiffness[i, j] = 0.5 * (stiffness[i, j] + stiffness[j, i])


@njit(**_JIT)
def _handle_wrench(positions, handle_nodes, handle_points, handle_centre, handle_rest, link_k, out_wrench):
    """Wrench on the handle (force, torque about ``handle_centre``) from its links at ``positions``."""
    rows = handle_nodes.size
    out_wrench[:] = 0.0
    for r in range(rows):
        i = handle_nodes[r]
        t, ux, uy, uz, _ = _spring(positions[i, 0] - handle_points[r, 0], positions[i, 1] - handle_points[r, 1],
                                   positions[i, 2] - handle_points[r, 2], handle_rest[r], link_k, True)
        fx, fy, fz = t * ux, t * uy, t * uz
        rx, ry, rz = (handle_points[r, 0] - handle_centre[0], handle_points[r, 1] - handle_centre[1],
                      handle_points[r, 2] - handle_centre[2])
        out_wrench[0] += fx
        out_wrench[1] += fy
        out_wrench[2] += fz
        out_wrench[3] += ry * fz - rz * fy
        out_wrench[4] += rz * fx - rx * fz
        out_wrench[5] += rx * fy - ry * fx


@njit(**_JIT)
def _chord_step(x, n, link_a, link_b, rest, handle_nodes, handle_points, handle_centre, handle_rest, attached, damage,
                anchors, surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k, weight, slack_tolerance,
                line_search_above, wrench_tolerance, band, factored_links, h_factored, factored_surface,
                factored_folding, wrench_at_x, out_positions, out_wrench):
    """The next solve of :func:`strip_newton` from ``x``, taken with the factor the last solve left
    in ``band`` (a chord step: a forces pass and one banded solve, no assembly or factorisation),
    and whether it confirms that the step has settled. True only if it is the step the next solve's
    first pass would take with a fresher matrix: the active set at ``x`` is the factor's (links
    within ``slack_tolerance`` of their rest length aside), the move is small enough that no line
    search would run, no slack link is overstretched and no node is pushed through the surface; and
    the handle's force at its end (``out_wrench``) is within ``wrench_tolerance`` of
    ``wrench_at_x``. Writes its positions into ``out_positions``."""
    nodes = x.shape[0]
    links = link_a.size
    rows = handle_nodes.size
    force = np.empty(3 * nodes)
    tension, unit, length = np.empty(links), np.empty((links, 3)), np.empty(links)
    h_tension, h_unit, h_length = np.empty(rows), np.empty((rows, 3)), np.empty(rows)
    depth = np.empty(nodes)
    folding = np.empty(nodes, np.bool_)
    _strip_forces(x, link_a, link_b, rest, handle_nodes, handle_points, handle_rest, attached, damage, anchors,
                  surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k, weight, force, tension, unit,
                  length, h_tension, h_unit, h_length, depth, folding)
    for s in range(links):
        # A link within slack_tolerance of its rest length may count either way: the solve's own
        # active set lets a slack link stretch that far before it counts it taut (measured: without
        # this leeway, links at rest in the attached part flip and 92 % of chord steps are refused).
        if (tension[s] > TAUT_TENSION) != factored_links[s] and abs(length[s] - rest[s]) > slack_tolerance:
            return False
    for r in range(rows):
        if (h_tension[r] > TAUT_TENSION) != h_factored[r]:
            return False
    for i in range(nodes):
        if (depth[i] < 0.0) != factored_surface[i] or folding[i] != factored_folding[i]:
            return False
    delta = force[:n].copy()
    banded_solve(band, delta, n)
    largest = 0.0
    for j in range(n):
        largest = max(largest, abs(delta[j]))
    if not largest <= line_search_above:  # NaN counts as too far
        return False
    out_positions[:] = x
    for j in range(n):
        out_positions[j // 3, j % 3] += delta[j]
    if _active_set_grows(out_positions, link_a, link_b, rest, handle_nodes, handle_points, handle_rest, surface_points,
                         normals, link_k, slack_tolerance, factored_links, h_factored, factored_surface, False):
        return False
    _handle_wrench(out_positions, handle_nodes, handle_points, handle_centre, handle_rest, link_k, out_wrench)
    for c in range(3):
        if not abs(out_wrench[c] - wrench_at_x[c]) <= wrench_tolerance:
            return False
    return True


@njit(**_JIT)
def strip_newton(x, window_columns, dt, link_a, link_b, rest, handle_nodes, handle_points, handle_centre, handle_rest,
                 attached, damage, anchors, surface_points, normals, fold, link_k, hook_k, hook_shear_k, surface_k,
                 weight, drag, slack_tolerance, max_node_step, line_search_above, line_search_steps, iterations,
                 wrench_tolerance, chord, out_positions, out_response, out_stiffness, out_wrench, band, scratch):
    """One strip step: up to ``iterations`` linearly implicit Euler solves of the strip with the
    handle's points held at ``handle_points``, each from where the last one ended, until the force on
    the handle changes by at most ``wrench_tolerance`` between two (``iterations=1``: one solve).

    Each solve is :func:`_linearised_solve`'s: the leading dofs (see :func:`solved_dofs`; the rest
    stay put), with its active set, trust region and line search. Only the last solve condenses the
    handle's coupling (``out_stiffness`` [6, 6], ``out_response`` [3N, 6], the nodes' linear response
    to each of the 6 handle motions): the earlier ones' would be overwritten unread. Writes the new
    node positions and the handle's wrench (``out_wrench`` [6]). ``band`` is scratch ([3N, kd + 1]
    with ``kd = 3 * rows + 2``, ``rows = handle_nodes.size``); ``scratch`` is a second positions
    buffer, and neither it nor ``out_positions`` may be ``x``. ``fold`` [N, 3] is, at a front node,
    the unit tangent toward the attached part (zero elsewhere): a front pushed that way, by a flap
    folded back over the attached part, opens its hooks with ``hook_k`` instead of shearing them (the
    sign of that push is taken at ``x``). The physics is documented in
    :class:`velcro_rl.envs.strip.Strip`.

    With ``chord``, each solve but the last is followed by a :func:`_chord_step`: the next solve
    taken with this solve's factor. If it confirms that the step has settled, its positions and
    force end the step (with the coupling condensed from that factor), and the step costs one
    solve fewer than the rule without it, whose confirming solve is a full one.

    Returns ``(passes, solves, chorded)``: the last solve's active-set passes, or SINGULAR if a
    solve's matrix was not positive definite (then ``out_positions`` is undefined and the coupling
    outputs are left as they were), how many (full) solves ran, and whether a chord step ended it.
    """
    rows = handle_nodes.size
    nodes = x.shape[0]
    n = solved_dofs(attached, rows, window_columns)
    h_tension, h_unit, h_length = np.empty(rows), np.empty((rows, 3)), np.empty(rows)
    h_factored = np.empty(rows, np.bool_)
    factored_links = np.empty(link_a.size, np.bool_)
    factored_surface, factored_folding = np.empty(nodes, np.bool_), np.empty(nodes, np.bool_)
    wrench = np.empty(6)
    chord_wrench = np.empty(6)
    previous = np.zeros(3)  # the last solve's force on the handle (read from the second on)
    source = x
    target = out_positions
    for solve in range(1, iterations + 1):
        passes = _linearised_solve(source, n, dt, link_a, link_b, rest, handle_nodes, handle_points, handle_rest,
                                   attached, damage, anchors, surface_points, normals, fold, link_k, hook_k,
                                   hook_shear_k, surface_k, weight, drag, slack_tolerance, max_node_step,
                                   line_search_above, line_search_steps, target, band, h_tension, h_unit, h_length,
                                   h_factored, factored_links, factored_surface, factored_folding)
        if passes == SINGULAR:
            return SINGULAR, solve, False
        _handle_wrench(target, handle_nodes, handle_points, handle_centre, handle_rest, link_k, wrench)
        settled = solve > 1
        for c in range(3):
            if not abs(wrench[c] - previous[c]) <= wrench_tolerance:  # NaN counts as a change
                settled = False
        if settled or solve == iterations:
            _condense_handle(band, n, handle_nodes, handle_points, handle_centre, h_tension, h_unit, h_length,
                             h_factored, link_k, out_response, out_stiffness)
            out_wrench[:] = wrench
            if solve % 2 == 0:  # the last solve wrote into scratch
                out_positions[:] = target
            return passes, solve, False
        # Solves alternate between the two buffers: odd ones write out_positions, even ones scratch.
        following = scratch if solve % 2 == 1 else out_positions
        if chord and _chord_step(target, n, link_a, link_b, rest, handle_nodes, handle_points, handle_centre,
                                 handle_rest, attached, damage, anchors, surface_points, normals, fold, link_k, hook_k,
                                 hook_shear_k, surface_k, weight, slack_tolerance, line_search_above,
                                 wrench_tolerance, band, factored_links, h_factored, factored_surface,
                                 factored_folding, wrench, following, chord_wrench):
            _condense_handle(band, n, handle_nodes, handle_points, handle_centre, h_tension, h_unit, h_length,
                             h_factored, link_k, out_response, out_stiffness)
            out_wrench[:] = chord_wrench
            if solve % 2 == 1:  # the chord step wrote into scratch
                out_positions[:] = following
            return passes, solve, True
        previous[:] = wrench[:3]
        source = target
        target = following
    return SINGULAR, 0, False  # only for iterations < 1 (StripParams refuses it): no solve ran


@njit(**_JIT)
def handle_lever(handle_points, handle_centre):
    """Distance from ``handle_centre`` to the farthest of the handle's attachment points."""
    largest = 0.0
    for r in range(handle_points.shape[0]):
        d2 = 0.0
        for c in range(3):
            d2 += (handle_points[r, c] - handle_centre[c]) ** 2
        largest = max(largest, d2)
    return math.sqrt(largest)


@njit(**_JIT)
def predict(positions, response, motion, lever):
    """Adds the linear response to a rigid handle motion, capped so that no node moves further than
    the handle's attachment points can (see ``Strip.predict``)."""
    nodes = positions.shape[0]
    moves = np.zeros(3 * nodes)
    for q in range(6):
        for j in range(3 * nodes):
            moves[j] += response[j, q] * motion[q]
    reach = math.sqrt(motion[0] ** 2 + motion[1] ** 2 + motion[2] ** 2) \
        + math.sqrt(motion[3] ** 2 + motion[4] ** 2 + motion[5] ** 2) * lever
    largest = 0.0
    for i in range(nodes):
        largest = max(largest, moves[3 * i] ** 2 + moves[3 * i + 1] ** 2 + moves[3 * i + 2] ** 2)
    largest = math.sqrt(largest)
    scale = reach / largest if largest > reach else 1.0
    for i in range(nodes):
        for c in range(3):
            positions[i, c] += scale * moves[3 * i + c]
