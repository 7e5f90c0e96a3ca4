"""Collisions with ``[[obstacles]]``: the contact geometry and the two solvers' passes.

Obstacles come as arrays (:class:`mfsim.scene.build.SceneArrays`), m of them: kind (m,) int64
(0 sphere, 1 box, 2 plane, 3 mesh); oa, ob (m, d): sphere centre / box min / plane point /
mesh SDF grid origin, and box max / plane unit normal / mesh SDF grid far corner; radius (m,):
sphere radius / mesh SDF grid spacing; friction, restitution (m,); sdf (total,) float64 every
mesh's signed distance values, obstacle o's at ``sdf[sdf_start[o]:]`` in C order of its grid
``sdf_dims[o]`` (nx, ny, nz) (zeros for the analytic shapes).

:func:`contact` says whether particle i is inside obstacle o and how to get it out (the
displacement and the outward normal); :func:`obstacle_collisions` (DDR, on positions) and
:func:`obstacle_collisions_velocity` (SPH, on velocities) apply the same friction and
restitution rule (docs/method.md (M6)). A mesh is sampled trilinearly, its normal the gradient
of that interpolant (:func:`sdf_sample`).
"""

from __future__ import annotations

import math

import numba

from mfsim.jit import kernel

#: pushes out of a mesh per particle and step: one step along the gradient leaves a residual
#: depth of second order in the step, so a few more make it vanish
_MESH_PUSHES = 4


@kernel(inline="always")
def sdf_sample(sdf, start, nx, ny, nz, ox, oy, oz, s, px, py, pz):
    """(phi, dphi/dx, dphi/dy, dphi/dz): the trilinear interpolant of a grid's values (origin
    o, spacing s) at p and its gradient within p's cell; (1, 0, 0, 0) outside the grid (the
    grid reaches past the mesh, so that is outside the solid), and for a non-finite p."""
    fx = (px - ox) / s
    fy = (py - oy) / s
    fz = (pz - oz) / s
    if not (0.0 <= fx <= nx - 1 and 0.0 <= fy <= ny - 1 and 0.0 <= fz <= nz - 1):
        return 1.0, 0.0, 0.0, 0.0
    i = min(int(fx), nx - 2)
    j = min(int(fy), ny - 2)
    k = min(int(fz), nz - 2)
    tx, ty, tz = fx - i, fy - j, fz - k
    b = start + (i * ny + j) * nz + k
    c000 = sdf[b]
    c001 = sdf[b + 1]
    c010 = sdf[b + nz]
    c011 = sdf[b + nz + 1]
    b1 = b + ny * nz
    c100 = sdf[b1]
    c101 = sdf[b1 + 1]
    c110 = sdf[b1 + nz]
    c111 = sdf[b1 + nz + 1]
    # along z, then y, then x
    c00 = c000 + (c001 - c000) * tz
    c01 = c010 + (c011 - c010) * tz
    c10 = c100 + (c101 - c100) * tz
    c11 = c110 + (c111 - c110) * tz
    c0 = c00 + (c01 - c00) * ty
    c1 = c10 + (c11 - c10) * ty
    phi = c0 + (c1 - c0) * tx
    gx = (c1 - c0) / s
    d0 = (c01 - c00) * (1.0 - tx) + (c11 - c10) * tx
    gy = d0 / s
    e00 = c001 - c000
    e01 = c011 - c010
    e10 = c101 - c100
    e11 = c111 - c110
    e0 = e00 + (e01 - e00) * ty
    e1 = e10 + (e11 - e10) * ty
    gz = (e0 + (e1 - e0) * tx) / s
    return phi, gx, gy, gz


@kernel(inline="always")
def contact(x, i, o, kind, oa, ob, radius, sdf, sdf_start, sdf_dims):
    """Whether particle i is inside obstacle o, and (hit, dx0, dx1, dx2, n0, n1, n2): the
    displacement that takes it to the surface and the outward unit normal there (components
    beyond d are 0)."""
    d = x.shape[1]
    k = kind[o]
    nrm0 = 0.0
    nrm1 = 0.0
    nrm2 = 0.0
    depth = 0.0
    if k == 0:
        r2 = 0.0
        for a in range(d):
            t = x[i, a] - oa[o, a]
            r2 += t * t
        if r2 >= radius[o] * radius[o]:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        r = math.sqrt(r2)
        depth = radius[o] - r
        if r > 0.0:
            nrm0 = (x[i, 0] - oa[o, 0]) / r
            nrm1 = (x[i, 1] - oa[o, 1]) / r
            if d == 3:
                nrm2 = (x[i, 2] - oa[o, 2]) / r
        else:
            nrm1 = 1.0
    elif k == 1:
        best = 1e300
        axis = 0
        sign = 1.0
        for a in range(d):
            lo = x[i, a] - oa[o, a]
            hi = ob[o, a] - x[i, a]
            if lo <= 0.0 or hi <= 0.0:
                return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            if lo < best:
                best, axis, sign = lo, a, -1.0
            if hi < best:
                best, axis, sign = hi, a, 1.0
        depth = best
        if axis == 0:
            nrm0 = sign
        elif axis == 1:
            nrm1 = sign
        else:
            nrm2 = sign
    elif k == 2:
        s = 0.0
        for a in range(d):
            s += (x[i, a] - oa[o, a]) * ob[o, a]
        if s >= 0.0:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        depth = -s
        nrm0 = ob[o, 0]
        nrm1 = ob[o, 1]
        if d == 3:
            nrm2 = ob[o, 2]
    else:
        st = sdf_start[o]
        nx, ny, nz = sdf_dims[o, 0], sdf_dims[o, 1], sdf_dims[o, 2]
        ox, oy, oz, sp = oa[o, 0], oa[o, 1], oa[o, 2], radius[o]
        px, py, pz = x[i, 0], x[i, 1], x[i, 2]
        dx0 = 0.0
        dx1 = 0.0
        dx2 = 0.0
        hit = False
        for _ in range(_MESH_PUSHES):
            phi, g0, g1, g2 = sdf_sample(
                sdf, st, nx, ny, nz, ox, oy, oz, sp, px + dx0, py + dx1, pz + dx2
            )
            if phi >= 0.0:
                break
            g = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            if not g > 0.0:
                break
            g0, g1, g2 = g0 / g, g1 / g, g2 / g
            if not hit:  # the contact normal: where the particle was found inside
                hit = True
                nrm0, nrm1, nrm2 = g0, g1, g2
            # phi / |grad phi| is the distance to the zero level of the local linear field
            step = -phi / g
            dx0 += step * g0
            dx1 += step * g1
            dx2 += step * g2
        return hit, dx0, dx1, dx2, nrm0, nrm1, nrm2
    return True, depth * nrm0, depth * nrm1, depth * nrm2, nrm0, nrm1, nrm2


@kernel(inline="always")
def surface_distance(x, i, o, kind, oa, ob, radius, sdf, sdf_start, sdf_dims):
    """(phi, n0, n1, n2): particle i's signed distance to obstacle o's surface (positive
    outside the solid, negative inside) and the outward unit normal of the nearest surface
    point (components beyond d are 0). A normal of (0, 0, 0) means "not known": a mesh's
    particle outside its distance grid (so farther than the grid's margin from the mesh), or
    where the field is flat. For the density walls' obstacle terms (docs/method.md (M22))."""
    d = x.shape[1]
    k = kind[o]
    if k == 0:
        r2 = 0.0
        for a in range(d):
            t = x[i, a] - oa[o, a]
            r2 += t * t
        r = math.sqrt(r2)
        if r == 0.0:
            return -radius[o], 0.0, 1.0, 0.0
        n0 = (x[i, 0] - oa[o, 0]) / r
        n1 = (x[i, 1] - oa[o, 1]) / r
        n2 = (x[i, 2] - oa[o, 2]) / r if d == 3 else 0.0
        return r - radius[o], n0, n1, n2
    if k == 1:
        # q_a > 0: outside the slab of axis a, by q_a
        out2 = 0.0
        qmax = -1e300
        amax = 0
        smax = 1.0
        q0 = 0.0
        q1 = 0.0
        q2 = 0.0
        for a in range(d):
            below = oa[o, a] - x[i, a]
            above = x[i, a] - ob[o, a]
            q, sg = (below, -1.0) if below > above else (above, 1.0)
            if q > qmax:
                qmax, amax, smax = q, a, sg
            if q > 0.0:
                out2 += q * q
                if a == 0:
                    q0 = sg * q
                elif a == 1:
                    q1 = sg * q
                else:
                    q2 = sg * q
        if out2 > 0.0:
            r = math.sqrt(out2)
            return r, q0 / r, q1 / r, q2 / r
        # inside: the nearest face
        n0 = smax if amax == 0 else 0.0
        n1 = smax if amax == 1 else 0.0
        n2 = smax if amax == 2 else 0.0
        return qmax, n0, n1, n2
    if k == 2:
        s = 0.0
        for a in range(d):
            s += (x[i, a] - oa[o, a]) * ob[o, a]
        n2 = ob[o, 2] if d == 3 else 0.0
        return s, ob[o, 0], ob[o, 1], n2
    st = sdf_start[o]
    nx, ny, nz = sdf_dims[o, 0], sdf_dims[o, 1], sdf_dims[o, 2]
    phi, g0, g1, g2 = sdf_sample(
        sdf, st, nx, ny, nz, oa[o, 0], oa[o, 1], oa[o, 2], radius[o], x[i, 0], x[i, 1], x[i, 2]
    )
    g = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    if not g > 0.0:
        return phi, 0.0, 0.0, 0.0
    return phi, g0 / g, g1 / g, g2 / g


@kernel(parallel=True)
def obstacle_collisions(
    x, x_prev, dt, kind, oa, ob, radius, friction, restitution, sdf, sdf_start, sdf_dims
):
    """Project particles out of solid obstacles (after relaxation, before the velocity update).

    On contact the implied velocity u = (x - x_prev) / dt is split at the surface normal n:
    u_n < 0 (into the solid) becomes -restitution u_n, the tangential part loses the fraction
    ``friction``; x_prev is set so that the velocity update yields it (Clavet 2005 sec. 6
    resolves collisions on positions the same way). Obstacles one after the other; arrays as in
    the module's docstring.
    """
    n, d = x.shape
    m = kind.shape[0]
    for i in numba.prange(n):
        for o in range(m):
            hit, dx0, dx1, dx2, nrm0, nrm1, nrm2 = contact(
                x, i, o, kind, oa, ob, radius, sdf, sdf_start, sdf_dims
            )
            if not hit:
                continue
            # velocity implied by this step's motion, split at the surface normal
            un = 0.0
            for a in range(d):
                na = nrm0 if a == 0 else (nrm1 if a == 1 else nrm2)
                un += (x[i, a] - x_prev[i, a]) / dt * na
            for a in range(d):
                na = nrm0 if a == 0 else (nrm1 if a == 1 else nrm2)
                da = dx0 if a == 0 else (dx1 if a == 1 else dx2)
                u = (x[i, a] - x_prev[i, a]) / dt
                ut = u - un * na
                un_new = -restitution[o] * un if un < 0.0 else un
                u_new = (1.0 - friction[o]) * ut + un_new * na
                x[i, a] += da
                x_prev[i, a] = x[i, a] - dt * u_new


@kernel(parallel=True)
def obstacle_collisions_velocity(
    x, v, kind, oa, ob, radius, friction, restitution, sdf, sdf_start, sdf_dims
):
    """The SPH baseline's obstacle pass (after the position update): a particle inside a
    solid moves out to its surface, v_n < 0 (into the solid) becomes -restitution v_n and the
    tangential velocity loses the fraction ``friction``. Arrays as in the module's docstring.
    """
    n, d = x.shape
    m = kind.shape[0]
    for i in numba.prange(n):
        for o in range(m):
            hit, dx0, dx1, dx2, nrm0, nrm1, nrm2 = contact(
                x, i, o, kind, oa, ob, radius, sdf, sdf_start, sdf_dims
            )
            if not hit:
                continue
            vn = 0.0
            for a in range(d):
                na = nrm0 if a == 0 else (nrm1 if a == 1 else nrm2)
                vn += v[i, a] * na
            vn_new = -restitution[o] * vn if vn < 0.0 else vn
            for a in range(d):
                na = nrm0 if a == 0 else (nrm1 if a == 1 else nrm2)
                da = dx0 if a == 0 else (dx1 if a == 1 else dx2)
                vt = v[i, a] - vn * na
                v[i, a] = (1.0 - friction[o]) * vt + vn_new * na
                x[i, a] += da
