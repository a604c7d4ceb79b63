"""Overlap volume of two tetrahedra (or of a tetrahedron and a wall) and its gradient: the geometric
core of a volume-based, energy-conserving normal contact law (Feng, Han and Owen 2012).

For a potential ``W(V)`` of the overlap volume ``V`` of two convex bodies A and B (e.g. ``W = k V``)
the contact force and torques are the exact derivatives of ``W`` with respect to the rigid motion of
the bodies, so the normal contact conserves energy.  This module computes, in Warp ``@wp.func``
code (float32, fixed-size buffers, no allocation), everything that these derivatives need.

Geometry (all exact for convex polyhedra)
-----------------------------------------
The overlap ``Omega = A n B`` is a convex polyhedron whose boundary consists of the parts of A's
faces inside B (``Gamma_A``) and the parts of B's faces inside A (``Gamma_B``).  Each of A's 4
triangular faces is clipped by B's 4 face planes, and each of B's faces by A's planes
(Sutherland-Hodgman); every clipped polygon is planar with the outward unit normal ``n_f`` of its
tet's face, area ``a_f`` and centroid ``c_f``.

* ``V = 1/3 sum_f a_f n_f . (c_f - o)`` (divergence theorem; ``o`` = area-weighted mean of the
  ``c_f``, a point of the overlap, so the terms carry no cancellation);
* volume centroid ``g = o + 1/(4V) sum_f h_f a_f (c_f - o)`` with ``h_f = n_f . (c_f - o)``: the
  overlap is the union of the (signed) cones from ``o`` over its faces, and a cone's centroid lies
  3/4 of the way from its apex to its base's centroid (no second moments, so a thin overlap keeps
  its centroid to float32 precision across its thickness);
* vector areas ``S_A = sum_{f in A} a_f n_f`` and ``S_B = sum_{f in B} a_f n_f``; the closed surface
  gives ``S_A + S_B = 0``.  Translating B by ``delta`` moves ``Gamma_B`` and changes the volume by
  ``delta . S_B``, so ``dV/dx_B = S_B = -S_A`` and ``dV/dx_A = S_A``;
* rotating B by a small angle ``theta`` about a point ``p`` moves ``x`` on ``Gamma_B`` by
  ``theta x (x - p)``, so ``dV/dtheta_B = int_{Gamma_B} (x - p) x n dS`` (and likewise for A).

Outputs (struct :class:`Overlap`, per unit stiffness, i.e. for ``W = V``)
-----------------------------------------------------------------------
* ``volume`` (m^3) and ``centroid`` (world, m) of the overlap;
* ``normal``: unit ``S / |S|`` with ``S = (S_A - S_B) / 2`` (the two exact expressions averaged),
  pointing from A to B; ``area = |S| = |dV/dx_B|`` (m^2): A's part of the overlap's boundary
  projected on the plane normal to ``S``.  For ``W = k V`` (``k`` in Pa = J/m^3) the force on B is
  ``F_B = k * area * normal`` (N) and on A ``F_A = -F_B``;
* ``torque`` (m^3): the torque on B about ``centroid`` per unit ``k``,
  ``-int_{Gamma_B} (x - g) x n dS`` (averaged with the equal ``+int_{Gamma_A} (x - g) x n dS``);
  the torque on A about ``centroid`` is ``-k * torque``.  About any point ``p``:
  ``tau_B = k * torque + (centroid - p) x F_B`` and ``tau_A = -k * torque + (centroid - p) x F_A``
  (:func:`overlap_wrench`).  The pair's angular momentum is conserved exactly;
* ``point`` and ``twist``: the same wrench as a force through ``point`` plus a couple ``twist``
  (m^3, per unit ``k``) about ``normal``: ``torque = (point - centroid) x S + twist * normal``,
  ``point`` = the point of the wrench's central axis nearest to ``centroid``.  ``twist`` is zero
  for a wall and for a flat patch, but not in general: two crossed edges lose overlap when turned
  about the normal, so no single contact point reproduces the exact torque.  Where ``area`` is
  (numerically) zero, ``point = centroid`` and ``twist = 0``; use ``torque``, which is always exact.

For a general ``W(V)`` multiply the force and torques by ``W'(V)`` instead of ``k``.  ``V = 0``
gives zero force and torque exactly.  The gradient vanishes, correctly, when one tet lies wholly
inside the other (``V`` does not change under small motions; the potential cannot push them apart),
and for identical tets (``V`` is at its maximum).

Conventions and robustness (float32)
------------------------------------
* Geometry is computed relative to the midpoint of the two vertex centroids (the tet's centroid
  for a wall), so large world coordinates cost no digits.  ``L`` = longest edge of the pair.
* Signed plane distances within ``PLANE_TOL_REL * L`` count as on the plane.  A clip emits a crossing
  point only where two consecutive vertices lie strictly on opposite sides, so no duplicate vertices
  arise.  A polygon lying wholly on a plane of the other body is kept only for A's faces on B's
  planes of the same orientation (a shared face of the overlap is counted once); B's faces on A's
  planes and faces on planes of opposite orientation (face-to-face touching, zero volume) are dropped.
* Polygons with area below ``AREA_REL * L^2`` are dropped; an overlap with ``V <= VOL_REL * L^3`` is
  reported as empty (all outputs zero, ``centroid`` still a point near the pair).
* Buffers: a polygon is three ``vec8`` (x, y, z).  A convex polygon clipped by one plane gains at most
  one vertex, so a triangle clipped by 4 planes has at most 7 vertices (a triangle intersected with a
  tet's section, itself a triangle or quadrilateral); 8 slots hold it, and any extra vertex that
  rounding could create is dropped.  The overlap boundary has at most 8 faces (4 + 4; 4 + 1 for a
  wall), kept as 8 slots of (area, centroid, normal); no polygon of the polyhedron is stored beyond
  the one being clipped.
* Pairs that one face plane separates (all 4 vertices of one tet outside a face plane of the other)
  return the empty result at once.

Accuracy (``tests/test_overlap.py``, float32 against float64 oracles, L = longest edge): volume
within 1.7e-8 L^3 (relative 5e-7 for V > 1e-3 L^3), ``dV/dx`` within 4e-8 L^2 and ``dV/dtheta``
within 7e-9 L^3 of float64 central differences, centroid within 1e-6 L (the rounding of 5 mm pairs'
world coordinates at 0.1 m).  The volume is ill-conditioned only for fat overlaps whose faces nearly
coincide pairwise (two almost identical tets turned by a small angle ``t`` against each other: the
crossing lines of nearly coplanar faces are found to ``eps32 L / t``; volume errors 1e-6 / 1e-5 /
7e-4 L^3 at ``t`` = 1e-2 / 1e-3 / 1e-4); the thin overlap of two nearly coplanar touching faces
(cracked faces) is not affected, its centroid ``o`` lies in the sliver.

API: :func:`tet_tet_overlap` and :func:`tet_halfspace_overlap` (``@wp.func``, return
:class:`Overlap`), :func:`overlap_wrench` (force and torques for a stiffness), the batch kernels
:data:`tet_overlap_kernel` / :data:`halfspace_overlap_kernel` with their launchers
:func:`launch_tet_overlap` / :func:`launch_halfspace_overlap`, and host wrappers :func:`tet_overlap` /
:func:`halfspace_overlap` (numpy in, float64 numpy out) for tests and scripts.  Cost on one CPU
core: 2.1 us per overlapping pair (the common plane: 1.8 us).

Wall (:func:`tet_halfspace_overlap`): the wall is the solid half-space behind the plane through
``plane_point`` whose unit normal ``plane_normal`` points into the domain.  A = the wall, B = the tet:
``normal`` is the wall normal (the force on the tet is ``+k * area * normal``), ``area`` is the area
of the tet's section by the wall plane, and the force acts through its centroid (``twist = 0``).
The wall's face in the overlap is the tet's section, obtained by clipping a large triangle of the wall
plane by the tet's 4 planes.
"""

# Warp needs ``float(0.0)`` / ``int(0)`` to declare a variable that a loop changes
# ruff: noqa: UP018, RUF046

import numpy as np
import warp as wp

from .narrow_phase import _unit_or_zero, mat43, vec8

# forward-only: the contact is not differentiated by Warp, and skipping the adjoint code
# shortens the compile of this loop-heavy module
wp.set_module_options({"enable_backward": False})


#: signed distances within PLANE_TOL_REL * L of a plane count as on it
PLANE_TOL_REL = wp.constant(1.0e-6)
#: clipped polygons with area below AREA_REL * L^2 are dropped
AREA_REL = wp.constant(1.0e-12)
#: overlaps with V <= VOL_REL * L^3 are empty
VOL_REL = wp.constant(1.0e-15)


@wp.struct
class Overlap:
    """Overlap of two bodies A and B, per unit stiffness (``W = V``): ``volume`` (m^3),
    ``centroid`` (world, m), unit ``normal`` from A to B (zero when ``area`` is 0), ``area`` = |dV/dx|
    (m^2), ``torque`` on B about ``centroid`` (m^3; on A: minus it), the central-axis ``point``
    nearest to ``centroid`` (m) and the couple ``twist`` about ``normal`` (m^3).

    The vertex depth: ``depth`` (m), the contraharmonic mean ``sum d_k^3 / sum d_k^2`` of the depths
    ``d_k`` of the vertices of either body that lie inside the other (a vertex's depth: the smooth
    minimum ``(sum_j h_j^-4)^(-1/4)`` of its distances ``h_j = H_j - N_j . v`` to the other's face
    planes, :func:`_vertex_depths`; for a wall, its distance to the plane; 0 when no vertex is
    inside, as in an edge-edge overlap, or when ``volume`` is 0). It is the depth of a lone vertex,
    of an edge or a face pressed flat (equal depths), and unlike the deepest vertex's depth it has no
    kink where two vertices are equally deep or a vertex is equally near two faces: the force field
    stays continuous as a face pressed flat rocks (the deepest vertex's jumps between its corners fed
    energy into a compressed block).
    Its gradient: ``depth_gradient`` (dimensionless) and ``depth_moment`` (m): moving B by ``delta``
    (A fixed) changes ``depth`` by ``-depth_gradient . delta``, and turning B by ``theta`` about a
    point ``p`` changes it by ``-(depth_moment + (centroid - p) x depth_gradient) . theta`` (A by
    ``theta``: the opposite), as point pushes ``w_k m_k`` at the vertices would, ``m_k`` the push
    normal of a vertex (A's outward face normals weighted by ``(d / h_j)^5`` for a vertex of B, minus
    B's for a vertex of A; a wall's normal), and
    ``w_k = d_k (3 d_k - 2 depth) / sum d^2`` (:func:`depth_wrench`)."""

    volume: float
    centroid: wp.vec3
    normal: wp.vec3
    area: float
    torque: wp.vec3
    point: wp.vec3
    twist: float
    depth: float
    depth_gradient: wp.vec3
    depth_moment: wp.vec3


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


@wp.func
def _triangle(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3):
    """The triangle (p0, p1, p2) as the first three slots of a polygon buffer (x, y, z vec8)."""
    px = vec8(0.0)
    py = vec8(0.0)
    pz = vec8(0.0)
    px[0] = p0[0]
    py[0] = p0[1]
    pz[0] = p0[2]
    px[1] = p1[0]
    py[1] = p1[1]
    pz[1] = p1[2]
    px[2] = p2[0]
    py[2] = p2[1]
    pz[2] = p2[2]
    return px, py, pz


@wp.func
def _longest_edge(V: mat43) -> float:
    l2 = float(0.0)
    for i in range(3):
        for j in range(i + 1, 4):
            e = V[j] - V[i]
            l2 = wp.max(l2, wp.dot(e, e))
    return wp.sqrt(l2)


@wp.func
def _tet_planes(V: mat43):
    """Outward unit normals (rows) and offsets of the tet's faces: face j (opposite vertex j) is
    ``dot(N[j], x) = H[j]`` and the tet is ``dot(N[j], x) <= H[j]`` for all j.  A flat face gets a
    zero normal (and offset 0)."""
    N = mat43()
    H = wp.vec4(0.0)
    for j in range(4):
        p0 = V[(j + 1) % 4]
        p1 = V[(j + 2) % 4]
        p2 = V[(j + 3) % 4]
        n = wp.cross(p1 - p0, p2 - p0)
        if wp.dot(n, V[j] - p0) > 0.0:
            n = -n
        n = _unit_or_zero(n)
        N[j] = n
        H[j] = wp.dot(n, (p0 + p1 + p2) / 3.0)
    return N, H


@wp.func
def _separated_by_face(V: mat43, N: mat43, H: wp.vec4, tol: float) -> bool:
    """True when all 4 vertices of ``V`` lie beyond (more than ``tol``) one of the planes (N, H)."""
    sep = False
    for j in range(4):
        n = N[j]
        if wp.dot(n, n) > 0.5:
            out = int(0)
            for i in range(4):
                if wp.dot(n, V[i]) - H[j] > tol:
                    out += 1
            if out == 4:
                sep = True
    return sep


@wp.func
def _clip(
    px: vec8,
    py: vec8,
    pz: vec8,
    cnt: int,
    N: mat43,
    H: wp.vec4,
    nplanes: int,
    fn: wp.vec3,
    keep_coplanar: bool,
    tol: float,
):
    """Clip the convex polygon (px, py, pz)[:cnt] by the half-spaces ``dot(N[k], x) <= H[k]``,
    k < nplanes (Sutherland-Hodgman).  Distances within ``tol`` count as 0.  A polygon lying wholly
    on a plane survives only if ``keep_coplanar`` and its face normal ``fn`` has the plane's
    orientation.  Returns the clipped polygon (same vertex order) and its vertex count."""
    for k in range(nplanes):
        if cnt > 0:
            n = N[k]
            h = H[k]
            d = vec8(0.0)
            npos = int(0)
            nneg = int(0)
            for i in range(8):
                if i < cnt:
                    di = n[0] * px[i] + n[1] * py[i] + n[2] * pz[i] - h
                    if wp.abs(di) <= tol:
                        di = 0.0
                    elif di > 0.0:
                        npos += 1
                    else:
                        nneg += 1
                    d[i] = di
            if npos == 0 and nneg == 0:
                if not keep_coplanar or wp.dot(fn, n) <= 0.0:
                    cnt = 0
            elif nneg == 0:
                cnt = 0  # outside, or touching in a point / an edge: no area
            elif npos > 0:
                ox = vec8(0.0)
                oy = vec8(0.0)
                oz = vec8(0.0)
                no = int(0)
                for i in range(8):
                    if i < cnt:
                        ip = (i + cnt - 1) % cnt
                        dc = d[i]
                        dp = d[ip]
                        if (dp < 0.0 and dc > 0.0) or (dp > 0.0 and dc < 0.0):
                            t = dp / (dp - dc)
                            if no < 8:
                                ox[no] = px[ip] + t * (px[i] - px[ip])
                                oy[no] = py[ip] + t * (py[i] - py[ip])
                                oz[no] = pz[ip] + t * (pz[i] - pz[ip])
                                no += 1
                        if dc <= 0.0 and no < 8:
                            ox[no] = px[i]
                            oy[no] = py[i]
                            oz[no] = pz[i]
                            no += 1
                px = ox
                py = oy
                pz = oz
                cnt = no
    return px, py, pz, cnt


@wp.func
def _poly_moments(px: vec8, py: vec8, pz: vec8, cnt: int, fn: wp.vec3, area_tol: float):
    """Area (>= 0) and centroid of a planar convex polygon with normal ``fn`` (vertices in cyclic
    order, either orientation), by a fan from its first vertex.  Below ``area_tol`` both are 0."""
    p0 = wp.vec3(px[0], py[0], pz[0])
    a = float(0.0)
    cs = wp.vec3(0.0)
    for i in range(1, 7):
        if i + 1 < cnt:
            u = wp.vec3(px[i], py[i], pz[i]) - p0
            v = wp.vec3(px[i + 1], py[i + 1], pz[i + 1]) - p0
            at = 0.5 * wp.dot(wp.cross(u, v), fn)
            a += at
            cs += at * (u + v)
    area = wp.abs(a)
    c = wp.vec3(0.0)
    if cnt >= 3 and area > area_tol:
        c = p0 + cs / (3.0 * a)
    else:
        area = 0.0
    return area, c


@wp.func
def _empty(org: wp.vec3) -> Overlap:
    r = Overlap()
    r.volume = 0.0
    r.centroid = org
    r.normal = wp.vec3(0.0)
    r.area = 0.0
    r.torque = wp.vec3(0.0)
    r.point = org
    r.twist = 0.0
    r.depth = 0.0
    r.depth_gradient = wp.vec3(0.0)
    r.depth_moment = wp.vec3(0.0)
    return r


@wp.struct
class _DepthSums:
    """Sums over the vertices inside the other body of their depths ``u = d / L`` and push normals
    ``m`` (positions ``p`` relative to the pair's origin): ``s2 = sum u^2``, ``s3 = sum u^3``,
    ``f2 = sum u^2 m``, ``f1 = sum u m``, ``t2 = sum u^2 p x m``, ``t1 = sum u p x m``."""

    s2: float
    s3: float
    f2: wp.vec3
    f1: wp.vec3
    t2: wp.vec3
    t1: wp.vec3


@wp.func
def _add_vertex(acc: _DepthSums, u: float, p: wp.vec3, m: wp.vec3) -> _DepthSums:
    r = acc
    u2 = u * u
    r.s2 = acc.s2 + u2
    r.s3 = acc.s3 + u2 * u
    r.f2 = acc.f2 + u2 * m
    r.f1 = acc.f1 + u * m
    pm = wp.cross(p, m)
    r.t2 = acc.t2 + u2 * pm
    r.t1 = acc.t1 + u * pm
    return r


@wp.func
def _vertex_depths(acc: _DepthSums, V: mat43, N: mat43, H: wp.vec4, sign: float, inv_L: float) -> _DepthSums:
    """Add the vertices of ``V`` inside the tet of face planes (``N``, ``H``). A vertex's depth is
    the smooth minimum ``d = (sum_j h_j^-4)^(-1/4)`` of its distances ``h_j = H_j - N_j . v`` to the
    planes (the nearest one's within 16% where two are equally near, and 0 as the vertex leaves
    through any face), its push normal ``sign sum_j (d / h_j)^5 N_j`` (``sign N_j`` moves ``h_j``)."""
    r = acc
    for i in range(4):
        h_min = float(1.0e30)
        for j in range(4):
            n = N[j]
            if wp.dot(n, n) > 0.5:
                h_min = wp.min(h_min, H[j] - wp.dot(n, V[i]))
        if h_min > 0.0 and h_min < 1.0e29:
            # in units of the nearest plane's distance: every ratio in (0, 1]
            total = float(0.0)
            for j in range(4):
                n = N[j]
                if wp.dot(n, n) > 0.5:
                    q = h_min / (H[j] - wp.dot(n, V[i]))
                    q2 = q * q
                    total += q2 * q2
            scale = 1.0 / wp.sqrt(wp.sqrt(total))  # d / h_min
            m = wp.vec3(0.0)
            for j in range(4):
                n = N[j]
                if wp.dot(n, n) > 0.5:
                    q = scale * h_min / (H[j] - wp.dot(n, V[i]))  # d / h_j
                    q2 = q * q
                    m += (q2 * q2 * q) * n
            r = _add_vertex(r, scale * h_min * inv_L, V[i], sign * m)
    return r


@wp.func
def _set_depth(ov: Overlap, acc: _DepthSums, L: float, org: wp.vec3) -> Overlap:
    """The vertex depth of ``ov`` and its gradient from the sums (see :class:`Overlap`)."""
    r = ov
    if acc.s2 > 0.0:
        u = acc.s3 / acc.s2
        grad = (3.0 * acc.f2 - 2.0 * u * acc.f1) / acc.s2
        moment = (3.0 * acc.t2 - 2.0 * u * acc.t1) / acc.s2  # about org
        r.depth = u * L
        r.depth_gradient = grad
        r.depth_moment = moment - wp.cross(ov.centroid - org, grad)
    return r


@wp.func
def _finish(
    fa: vec8,
    fcx: vec8,
    fcy: vec8,
    fcz: vec8,
    fnx: vec8,
    fny: vec8,
    fnz: vec8,
    nf: int,
    na: int,
    a_only: bool,
    L: float,
    org: wp.vec3,
) -> Overlap:
    """Volume, centroid, vector area and torque from the ``nf`` boundary polygons (the first ``na``
    on A's boundary); coordinates relative to ``org``.  The vector area and torque average A's and
    B's expressions, or take A's alone with ``a_only`` (a wall: its one face has the exact normal)."""
    atot = float(0.0)
    osum = wp.vec3(0.0)
    for f in range(8):
        if f < nf:
            atot += fa[f]
            osum += fa[f] * wp.vec3(fcx[f], fcy[f], fcz[f])
    if atot <= 0.0:
        return _empty(org)
    o = osum / atot
    vol3 = float(0.0)
    q4 = wp.vec3(0.0)
    for f in range(8):
        if f < nf:
            rc = wp.vec3(fcx[f], fcy[f], fcz[f]) - o
            ha = fa[f] * wp.dot(wp.vec3(fnx[f], fny[f], fnz[f]), rc)  # height x area of the cone over face f
            vol3 += ha
            q4 += ha * rc
    vol = vol3 / 3.0
    if vol <= VOL_REL * L * L * L:
        return _empty(org + o)
    g = o + q4 / (4.0 * vol)
    s_a = wp.vec3(0.0)
    s_b = wp.vec3(0.0)
    m_a = wp.vec3(0.0)
    m_b = wp.vec3(0.0)
    for f in range(8):
        if f < nf:
            an = fa[f] * wp.vec3(fnx[f], fny[f], fnz[f])
            m = wp.cross(wp.vec3(fcx[f], fcy[f], fcz[f]) - g, an)
            if f < na:
                s_a += an
                m_a += m
            else:
                s_b += an
                m_b += m
    s = 0.5 * (s_a - s_b)
    tau = 0.5 * (m_a - m_b)
    if a_only:
        s = s_a
        tau = m_a
    area = wp.length(s)
    r = _empty(org + g)
    r.volume = vol
    r.torque = tau
    if area > AREA_REL * L * L:
        nrm = s / area
        r.normal = nrm
        r.area = area
        r.point = org + g + wp.cross(s, tau) / (area * area)
        r.twist = wp.dot(tau, nrm)
    return r


# --------------------------------------------------------------------------------------
# tet vs tet, tet vs wall
# --------------------------------------------------------------------------------------


@wp.func
def tet_tet_overlap(
    a0: wp.vec3, a1: wp.vec3, a2: wp.vec3, a3: wp.vec3, b0: wp.vec3, b1: wp.vec3, b2: wp.vec3, b3: wp.vec3
) -> Overlap:
    """Overlap of tets A = (a0..a3) and B = (b0..b3) (world coordinates, m), per unit stiffness;
    see the module docstring for the definitions and signs (normal from A to B)."""
    ca = 0.25 * (a0 + a1 + a2 + a3)
    cb = 0.25 * (b0 + b1 + b2 + b3)
    org = 0.5 * (ca + cb)
    A = wp.matrix_from_rows(a0 - org, a1 - org, a2 - org, a3 - org)
    B = wp.matrix_from_rows(b0 - org, b1 - org, b2 - org, b3 - org)
    L = wp.max(wp.max(_longest_edge(A), _longest_edge(B)), 1.0e-30)
    tol = PLANE_TOL_REL * L
    area_tol = AREA_REL * L * L
    NA, HA = _tet_planes(A)
    NB, HB = _tet_planes(B)
    if _separated_by_face(B, NA, HA, tol) or _separated_by_face(A, NB, HB, tol):
        return _empty(org)

    fa = vec8(0.0)
    fcx = vec8(0.0)
    fcy = vec8(0.0)
    fcz = vec8(0.0)
    fnx = vec8(0.0)
    fny = vec8(0.0)
    fnz = vec8(0.0)
    nfaces = int(8)
    for f in range(nfaces):
        j = f % 4
        V = A
        NC = NB
        HC = HB
        fn = NA[j]
        keep = True
        if f >= 4:
            V = B
            NC = NA
            HC = HA
            fn = NB[j]
            keep = False
        p0 = V[(j + 1) % 4]
        p1 = V[(j + 2) % 4]
        p2 = V[(j + 3) % 4]
        px, py, pz = _triangle(p0, p1, p2)
        cnt = int(3)
        if wp.dot(fn, fn) < 0.5:
            cnt = 0  # flat face: no area
        px, py, pz, cnt = _clip(px, py, pz, cnt, NC, HC, 4, fn, keep, tol)
        a, c = _poly_moments(px, py, pz, cnt, fn, area_tol)
        fa[f] = a
        fcx[f] = c[0]
        fcy[f] = c[1]
        fcz[f] = c[2]
        fnx[f] = fn[0]
        fny[f] = fn[1]
        fnz[f] = fn[2]
    ov = _finish(fa, fcx, fcy, fcz, fnx, fny, fnz, 8, 4, False, L, org)
    if ov.volume > 0.0:
        acc = _DepthSums()
        acc = _vertex_depths(acc, B, NA, HA, 1.0, 1.0 / L)
        acc = _vertex_depths(acc, A, NB, HB, -1.0, 1.0 / L)
        ov = _set_depth(ov, acc, L, org)
    return ov


@wp.func
def tet_halfspace_overlap(
    v0: wp.vec3, v1: wp.vec3, v2: wp.vec3, v3: wp.vec3, plane_point: wp.vec3, plane_normal: wp.vec3
) -> Overlap:
    """Overlap of the tet (v0..v3) with the solid wall behind the plane through ``plane_point``
    whose normal ``plane_normal`` points into the domain (normalized here; zero means +z).
    A = the wall, B = the tet: the force on the tet is ``+k * area * normal``."""
    nw = _unit_or_zero(plane_normal)
    if wp.dot(nw, nw) < 0.5:
        nw = wp.vec3(0.0, 0.0, 1.0)
    org = 0.25 * (v0 + v1 + v2 + v3)
    V = wp.matrix_from_rows(v0 - org, v1 - org, v2 - org, v3 - org)
    L = wp.max(_longest_edge(V), 1.0e-30)
    tol = PLANE_TOL_REL * L
    area_tol = AREA_REL * L * L
    hw = wp.dot(nw, plane_point - org)
    NT, HT = _tet_planes(V)
    NW = mat43()
    NW[0] = nw
    HW = wp.vec4(0.0)
    HW[0] = hw
    dmin = float(1.0e30)
    rmax = float(0.0)
    for i in range(4):
        dmin = wp.min(dmin, wp.dot(nw, V[i]) - hw)
        rmax = wp.max(rmax, wp.length(V[i]))
    if dmin >= -tol:
        return _empty(org)

    fa = vec8(0.0)
    fcx = vec8(0.0)
    fcy = vec8(0.0)
    fcz = vec8(0.0)
    fnx = vec8(0.0)
    fny = vec8(0.0)
    fnz = vec8(0.0)
    # face 0: the wall plane (A), a triangle around the tet (inradius 1.25 rmax) clipped by the tet
    ax = wp.vec3(1.0, 0.0, 0.0)
    if wp.abs(nw[0]) > 0.57735:
        ax = wp.vec3(0.0, 1.0, 0.0)
    t1 = wp.normalize(wp.cross(nw, ax))
    t2 = wp.cross(nw, t1)
    rad = 2.5 * rmax + L
    q = hw * nw
    px = vec8(0.0)
    py = vec8(0.0)
    pz = vec8(0.0)
    for k in range(3):
        ang = float(k) * 2.0943951
        p = q + rad * (wp.cos(ang) * t1 + wp.sin(ang) * t2)
        px[k] = p[0]
        py[k] = p[1]
        pz[k] = p[2]
    px, py, pz, cnt = _clip(px, py, pz, 3, NT, HT, 4, nw, True, tol)
    a0, c0 = _poly_moments(px, py, pz, cnt, nw, area_tol)
    fa[0] = a0
    fcx[0] = c0[0]
    fcy[0] = c0[1]
    fcz[0] = c0[2]
    fnx[0] = nw[0]
    fny[0] = nw[1]
    fnz[0] = nw[2]
    # faces 1..4: the tet's faces (B) clipped by the wall
    nfaces = int(4)
    for j in range(nfaces):
        fn = NT[j]
        p0 = V[(j + 1) % 4]
        p1 = V[(j + 2) % 4]
        p2 = V[(j + 3) % 4]
        px, py, pz = _triangle(p0, p1, p2)
        cnt = int(3)
        if wp.dot(fn, fn) < 0.5:
            cnt = 0
        px, py, pz, cnt = _clip(px, py, pz, cnt, NW, HW, 1, fn, False, tol)
        af, cf = _poly_moments(px, py, pz, cnt, fn, area_tol)
        fa[j + 1] = af
        fcx[j + 1] = cf[0]
        fcy[j + 1] = cf[1]
        fcz[j + 1] = cf[2]
        fnx[j + 1] = fn[0]
        fny[j + 1] = fn[1]
        fnz[j + 1] = fn[2]
    ov = _finish(fa, fcx, fcy, fcz, fnx, fny, fnz, 5, 1, True, L, org)
    if ov.volume > 0.0:
        acc = _DepthSums()
        for i in range(4):
            d = hw - wp.dot(nw, V[i])
            if d > 0.0:
                acc = _add_vertex(acc, d / L, V[i], nw)
        ov = _set_depth(ov, acc, L, org)
    return ov


@wp.func
def overlap_wrench(ov: Overlap, k: float, ca: wp.vec3, cb: wp.vec3):
    """Force on B (N) and torques on A about ``ca`` and on B about ``cb`` (world points, m; N m) for
    the potential ``W = k V`` (``k`` in Pa = J/m^3); for ``W(V)`` pass ``k = W'(V)``.  Returns
    ``(force_b, torque_a, torque_b)``; the force on A is ``-force_b``."""
    f = (k * ov.area) * ov.normal
    tb = k * ov.torque + wp.cross(ov.centroid - cb, f)
    ta = -k * ov.torque - wp.cross(ov.centroid - ca, f)
    return f, ta, tb


@wp.func
def depth_wrench(ov: Overlap, g: float, ca: wp.vec3, cb: wp.vec3):
    """Force on B (N) and torques on A about ``ca`` and on B about ``cb`` (N m) for the potential
    ``W = g depth`` (``g`` in N; for ``W(depth)`` pass ``g = dW/d depth``): the vertex pushes of
    :class:`Overlap`. Returns ``(force_b, torque_a, torque_b)``; the force on A is ``-force_b``."""
    f = g * ov.depth_gradient
    couple = g * ov.depth_moment
    tb = couple + wp.cross(ov.centroid - cb, f)
    ta = -couple - wp.cross(ov.centroid - ca, f)
    return f, ta, tb


# --------------------------------------------------------------------------------------
# batch kernels, launchers and host wrappers
# --------------------------------------------------------------------------------------


@wp.kernel
def tet_overlap_kernel(
    verts_a: wp.array2d(dtype=wp.vec3),
    verts_b: wp.array2d(dtype=wp.vec3),
    out: wp.array(dtype=Overlap),
    force_b: wp.array(dtype=wp.vec3),
    torque_a: wp.array(dtype=wp.vec3),
    torque_b: wp.array(dtype=wp.vec3),
):
    """One thread per pair ``verts_a[i, 0:4]`` vs ``verts_b[i, 0:4]``; the wrench for ``k = 1``
    with torques about the tets' vertex centroids."""
    i = wp.tid()
    a0 = verts_a[i, 0]
    a1 = verts_a[i, 1]
    a2 = verts_a[i, 2]
    a3 = verts_a[i, 3]
    b0 = verts_b[i, 0]
    b1 = verts_b[i, 1]
    b2 = verts_b[i, 2]
    b3 = verts_b[i, 3]
    ov = tet_tet_overlap(a0, a1, a2, a3, b0, b1, b2, b3)
    f, ta, tb = overlap_wrench(ov, 1.0, 0.25 * (a0 + a1 + a2 + a3), 0.25 * (b0 + b1 + b2 + b3))
    out[i] = ov
    force_b[i] = f
    torque_a[i] = ta
    torque_b[i] = tb


@wp.kernel
def halfspace_overlap_kernel(
    verts: wp.array2d(dtype=wp.vec3),
    plane_point: wp.array(dtype=wp.vec3),
    plane_normal: wp.array(dtype=wp.vec3),
    out: wp.array(dtype=Overlap),
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
):
    """One thread per tet ``verts[i, 0:4]`` vs the wall ``(plane_point[i], plane_normal[i])``; the
    force and torque (about the tet's vertex centroid) on the tet for ``k = 1``."""
    i = wp.tid()
    v0 = verts[i, 0]
    v1 = verts[i, 1]
    v2 = verts[i, 2]
    v3 = verts[i, 3]
    ov = tet_halfspace_overlap(v0, v1, v2, v3, plane_point[i], plane_normal[i])
    c = 0.25 * (v0 + v1 + v2 + v3)
    f, _ta, tb = overlap_wrench(ov, 1.0, c, c)
    out[i] = ov
    force[i] = f
    torque[i] = tb


def launch_tet_overlap(verts_a, verts_b, out, force_b, torque_a, torque_b, device=None):
    """Launch :data:`tet_overlap_kernel` over ``verts_a.shape[0]`` pairs (no-op when 0).

    ``verts_a``, ``verts_b``: ``wp.array2d(dtype=wp.vec3)`` of shape (n, 4) (m); ``out``:
    ``wp.array(dtype=Overlap)`` of length n; ``force_b``, ``torque_a``, ``torque_b``:
    ``wp.array(dtype=wp.vec3)`` of length n (k = 1: m^2 and m^3).  ``device`` defaults to
    ``verts_a.device``."""
    n = verts_a.shape[0]
    if n == 0:
        return
    wp.launch(
        tet_overlap_kernel,
        dim=n,
        inputs=[verts_a, verts_b],
        outputs=[out, force_b, torque_a, torque_b],
        device=verts_a.device if device is None else device,
    )


def launch_halfspace_overlap(verts, plane_point, plane_normal, out, force, torque, device=None):
    """Launch :data:`halfspace_overlap_kernel` over ``verts.shape[0]`` tets (no-op when 0);
    ``plane_point``/``plane_normal`` are per-tet ``wp.array(dtype=wp.vec3)``, ``force``/``torque``
    ``wp.array(dtype=wp.vec3)`` (k = 1, torque about the tet's vertex centroid)."""
    n = verts.shape[0]
    if n == 0:
        return
    wp.launch(
        halfspace_overlap_kernel,
        dim=n,
        inputs=[verts, plane_point, plane_normal],
        outputs=[out, force, torque],
        device=verts.device if device is None else device,
    )


def _struct_to_dict(arr) -> dict:
    rec = arr.numpy()
    return {name: np.asarray(rec[name], dtype=np.float64) for name in rec.dtype.names}


def tet_overlap(verts_a, verts_b, device="cpu") -> dict:
    """Host wrapper: overlap of n tet pairs, ``verts_a``/``verts_b`` array-like of shape (n, 4, 3)
    (m, run in float32).  Returns float64 numpy arrays keyed by the :class:`Overlap` fields
    (``volume`` (n,), ``centroid`` (n, 3), ...) plus ``force_b``, ``torque_a``, ``torque_b`` (n, 3)
    for ``k = 1`` (torques about the vertex centroids)."""
    a = np.ascontiguousarray(np.asarray(verts_a, dtype=np.float32).reshape(-1, 4, 3))
    b = np.ascontiguousarray(np.asarray(verts_b, dtype=np.float32).reshape(-1, 4, 3))
    n = a.shape[0]
    out = wp.zeros(n, dtype=Overlap, device=device)
    vecs = [wp.zeros(n, dtype=wp.vec3, device=device) for _ in range(3)]
    if n > 0:
        wa = wp.array(a, dtype=wp.vec3, device=device)
        wb = wp.array(b, dtype=wp.vec3, device=device)
        launch_tet_overlap(wa, wb, out, *vecs, device=device)
    res = _struct_to_dict(out)
    for name, v in zip(("force_b", "torque_a", "torque_b"), vecs):
        res[name] = v.numpy().astype(np.float64).reshape(-1, 3)
    return res


def halfspace_overlap(verts, plane_point, plane_normal, device="cpu") -> dict:
    """Host wrapper: overlap of n tets (n, 4, 3) with walls; ``plane_point``/``plane_normal`` of
    shape (3,) (shared) or (n, 3).  Returns the :class:`Overlap` fields plus ``force`` and ``torque``
    (about the vertex centroid) on the tet for ``k = 1``, as float64 numpy arrays."""
    v = np.ascontiguousarray(np.asarray(verts, dtype=np.float32).reshape(-1, 4, 3))
    n = v.shape[0]
    pp = np.ascontiguousarray(np.broadcast_to(np.asarray(plane_point, dtype=np.float32), (n, 3)))
    pn = np.ascontiguousarray(np.broadcast_to(np.asarray(plane_normal, dtype=np.float32), (n, 3)))
    out = wp.zeros(n, dtype=Overlap, device=device)
    force = wp.zeros(n, dtype=wp.vec3, device=device)
    torque = wp.zeros(n, dtype=wp.vec3, device=device)
    if n > 0:
        launch_halfspace_overlap(
            wp.array(v, dtype=wp.vec3, device=device),
            wp.array(pp, dtype=wp.vec3, device=device),
            wp.array(pn, dtype=wp.vec3, device=device),
            out,
            force,
            torque,
            device=device,
        )
    res = _struct_to_dict(out)
    res["force"] = force.numpy().astype(np.float64).reshape(-1, 3)
    res["torque"] = torque.numpy().astype(np.float64).reshape(-1, 3)
    return res
