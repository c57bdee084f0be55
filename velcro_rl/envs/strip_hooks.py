"""Compiled kernels of the hooks' state between strip steps, written as plain loops for numba: which
front nodes fold (:func:`mark_folded_fronts`, taken before a step) and the hooks' damage and breaks
(:func:`break_hooks`, after the handle has moved). :class:`velcro_rl.envs.strip.Strip` owns the state
and documents the physics; the step itself is in :mod:`velcro_rl.envs.strip_kernels`.
"""

from __future__ import annotations

import math

from numba import njit

from velcro_rl.envs.banded import JIT as _JIT


@njit(**_JIT)
def mark_folded_fronts(positions, attached, along, handle_points, rows, out_fold):
    """Writes ``out_fold`` [N, 3]: at each front node (attached, with its neighbour toward the handle
    let go, or in the first column) whose flap leans toward the attached part (the link to that
    neighbour, or to the handle's point, has a positive component along ``along``), the node's unit
    tangent ``along``; zero elsewhere (see ``Strip._update_fold``)."""
    out_fold[:] = 0.0
    for i in range(positions.shape[0]):
        first_column = i < rows
        if not attached[i] or (not first_column and attached[i - rows]):
            continue
        lean = 0.0
        for c in range(3):
            behind = handle_points[i, c] if first_column else positions[i - rows, c]
            lean += (behind - positions[i, c]) * along[i, c]
        if lean > 0.0:
            for c in range(3):
                out_fold[i, c] = along[i, c]


@njit(**_JIT)
def break_hooks(positions, anchors, normals, fold, attached, damage, normal_break, shear_break, onset, out_broken):
    """Advances the hooks' damage from their displacements and breaks, for good, those fully let go;
    writes their indices into ``out_broken`` and returns how many.

    A node's displacement is measured against its strength ellipsoid,
    ``lam = sqrt((max(normal, 0) / normal_break)^2 + shear^2 / shear_break^2)``. Its hooks let go one
    after another between ``lam = onset`` and ``lam = 1``: ``damage`` (the share gone, never
    decreasing) becomes ``(lam - onset) / (1 - onset)``, and at ``lam >= 1`` the node is detached.
    ``onset >= 1`` is the all-at-once snap. At a front node (``fold`` [N, 3] nonzero, see
    :func:`velcro_rl.envs.strip_kernels.strip_newton`) a displacement toward the attached part counts as
    opening, against ``normal_break``.
    """
    count = 0
    for i in range(positions.shape[0]):
        if not attached[i]:
            continue
        normal = 0.0
        folded = 0.0
        total = 0.0
        for c in range(3):
            d = positions[i, c] - anchors[i, c]
            normal += d * normals[i, c]
            folded += d * fold[i, c]
            total += d * d
        folded = max(folded, 0.0)
        shear2 = max(total - normal * normal - folded * folded, 0.0)
        lam = math.sqrt((max(normal, 0.0) ** 2 + folded * folded) / normal_break ** 2 + shear2 / shear_break ** 2)
        if lam >= 1.0:
            attached[i] = False
            damage[i] = 1.0
            out_broken[count] = i
            count += 1
        elif lam > onset:
            damage[i] = max(damage[i], (lam - onset) / (1.0 - onset))
    return count
