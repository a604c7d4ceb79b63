"""Broad phase for block-block contact: a compact (CSR) candidate list over a hash grid.

Block ``i``'s partners ``j > i`` lie in ``candidate_block[candidate_start[i] : candidate_start[i + 1]]``
(int32), in ascending order, and ``candidate_owner`` holds ``i`` for each of these slots; the list
has ``total = candidate_start[N]`` slots, stored in arrays of a larger ``capacity``. A build is two
launches of :func:`candidate_kernel` over the blocks: a counting pass (``candidate_count[i]``), an
exclusive prefix sum (``wp.utils.array_scan``) giving ``candidate_start`` (N + 1,), then a fill pass
that writes every block's partners into its own range. Every block writes only its own range in
sorted order, so a build is deterministic (the same on every device whatever order the hash grid
visits points in). The per-step kernels read ``total`` from ``candidate_start[N]`` on the device and
are launched over the capacity, so a captured CUDA graph stays valid until the capacity grows.

A pair ``(i, j)``, ``j > i``, is a candidate when

- the axis-aligned bounding boxes of the current world vertices of both blocks, each expanded by
  ``skin / 2`` on every side, overlap (closed intervals on all three axes); and
- it is not excluded (:func:`pair_excluded`): (a) an intact beam joins ``i`` and ``j``; and, by the
  ``exclude_vertex_neighbours`` mode, (b1) ``i`` and ``j`` belong to the same grain, share a rest-mesh
  vertex and every beam of both is intact (the vertex-neighbour rule), (b2) they share a rest-mesh vertex
  (always), or (f) they lie in the same fragment (connected over intact beams, labelled at the build
  by :func:`launch_fragment_labels`) and are not the two sides of a broken beam. Mode (f) is the one
  the simulation uses: inside a fragment the beams carry the load, and rigid tets of a deforming
  bonded lattice overlap their edge neighbours, so letting such pairs push (as (b1) does once a beam
  near them broke) sets off breakage cascades; the faces of a crack (the two tets of a broken beam)
  still push on each other, and pieces that have come apart interact fully.

World vertex ``k`` of block ``i`` is ``block_rest_position[i] + block_displacement[i] +
quat_rotate(block_orientation[i], block_rest_vertices[4 i + k])`` (m, float32), as everywhere else.

Neighbour search (:func:`candidate_kernel`): a ``wp.HashGrid`` over the current block centroids
``c = x0 + u``. Each expanded box lies inside the cube ``c_i +- e_i`` where ``e_i`` is the box's largest
half-extent measured from the centroid (``block_extent``, which already includes ``skin / 2``). If the
boxes of ``i`` and ``j`` overlap then on every axis ``|c_i - c_j| <= e_i + e_j <= e_i + max_k e_k``
(the centroid of each block lies inside its own box, and two overlapping intervals are within the sum
of their half-widths measured from any interior points). ``wp.hash_grid_query(grid, c_i, R)`` visits
every cell that intersects the cube ``c_i +- R`` (with the grid's periodic wrap, which only adds
points), hence every centroid within Chebyshev distance ``R`` of ``c_i``; with
``R = e_i + max_extent`` (plus a relative float32 margin of ``1e-5``, see :data:`QUERY_MARGIN`) no
overlapping pair can be missed whatever the cell size. The cell size (host side, about
``2 max radius + skin``) only affects speed. ``e_i <= r_i + skin / 2`` with ``r_i`` the block radius,
so ``R <= r_i + r_max + skin``.

Verlet skin (:func:`motion_kernel`): after a build, the current box of a block whose every vertex has
moved by at most ``skin / 2`` lies inside its expanded build box, so every pair that can touch is in
the list. The kernel bounds each block's largest vertex motion since the build by
``|u - u_build| + 2 |vec(q q_build^-1)| r_i``: a rotation by angle ``theta`` moves a point at distance
``<= r_i`` from the centroid by at most the chord ``2 sin(theta / 2) r_i`` (and ``|vec(q)| =
sin(theta / 2)`` for a unit quaternion; this is tighter than ``theta r_i``). The maximum over blocks is
accumulated into ``watch[0]`` (m) with ``atomic_max``; it is reset only by a build, so launching the
kernel every step records the largest motion over a whole chunk of steps. :func:`beam_change_kernel`
sets ``watch[1] = 1`` when any beam broke since the build (the exclusions of the list are stale).

Host interface: :class:`granwarp.broad_phase.BroadPhase`.
"""

import warp as wp

from .launching import launch

wp.set_module_options({"enable_backward": False})

#: relative enlargement of the hash-grid query radius that covers float32 rounding of ``c +- R``
#: and of the extents (a few ulps would do; extra points are filtered by the exact box test)
QUERY_MARGIN = wp.constant(1.0e-5)

# indices into the broad phase's int32 ``counters`` array
#: ``exclude_vertex_neighbours`` mode (f): pairs of one fragment are excluded
EXCLUDE_FRAGMENT = wp.constant(3)

OVERFLOW = wp.constant(0)  #: unused since the compact layout (kept 0 for the counters' layout)
MAX_NEEDED = wp.constant(1)  #: largest number of partners ``j > i`` of one block (counting pass)
TOTAL = wp.constant(2)  #: number of candidate pairs (sum of ``candidate_count``, counting pass)
#: :func:`candidate_kernel` modes
COUNT_PASS = wp.constant(0)
FILL_PASS = wp.constant(1)


# ----------------------------------------------------------------------------------------- helpers
@wp.func
def share_vertex(a: wp.vec4i, b: wp.vec4i) -> bool:
    """True when the two blocks' global rest-mesh vertex ids have one in common."""
    for k in range(4):
        for m in range(4):
            if a[k] == b[m]:
                return True
    return False


@wp.func
def all_beams_intact(beams: wp.vec4i, beam_intact: wp.array(dtype=wp.int32)) -> bool:
    """True when every beam id of ``beams`` (-1 = no beam) is still intact."""
    for k in range(4):
        b = beams[k]
        if b >= 0:
            if beam_intact[b] == 0:
                return False
    return True


@wp.func
def bonded(
    j: int,
    beams_i: wp.vec4i,
    beam_blocks: wp.array(dtype=wp.vec2i),
    beam_intact: wp.array(dtype=wp.int32),
) -> bool:
    """True when one of block ``i``'s beams (``beams_i``) is intact and has ``j`` as its other end."""
    for k in range(4):
        b = beams_i[k]
        if b >= 0:
            if beam_intact[b] != 0:
                e = beam_blocks[b]
                if e[0] == j or e[1] == j:
                    return True
    return False


@wp.func
def joined_by_broken(
    j: int, beams_i: wp.vec4i, beam_blocks: wp.array(dtype=wp.vec2i), beam_intact: wp.array(dtype=wp.int32)
) -> bool:
    """True when one of block ``i``'s broken beams has ``j`` as its other end (the faces of a crack)."""
    for k in range(4):
        b = beams_i[k]
        if b >= 0:
            if beam_intact[b] == 0:
                e = beam_blocks[b]
                if e[0] == j or e[1] == j:
                    return True
    return False


@wp.func
def pair_excluded(
    i: int,
    j: int,
    block_grain: wp.array(dtype=wp.int32),
    block_vertex_ids: wp.array(dtype=wp.vec4i),
    block_beams: wp.array(dtype=wp.vec4i),
    beam_blocks: wp.array(dtype=wp.vec2i),
    beam_intact: wp.array(dtype=wp.int32),
    exclude_vertex_neighbours: int,
    block_fragment: wp.array(dtype=wp.int32),
) -> bool:
    """True when blocks ``i`` and ``j`` must not interact by contact (rules above).

    ``block_beams`` (N,) vec4i: beam ids of each block, -1 padded; ``block_vertex_ids`` (N,) vec4i:
    global rest-mesh vertex ids; ``exclude_vertex_neighbours``: 0 rule (a) only, 1 (b1), 2 (b2),
    3 (f); ``block_fragment`` (N,) int32: fragment label of each block (read in mode 3 only).
    """
    beams_i = block_beams[i]
    if exclude_vertex_neighbours == EXCLUDE_FRAGMENT:
        if block_fragment[i] == block_fragment[j]:
            return not joined_by_broken(j, beams_i, beam_blocks, beam_intact)
        return False
    if bonded(j, beams_i, beam_blocks, beam_intact):
        return True
    if exclude_vertex_neighbours != 0:
        if block_grain[i] == block_grain[j]:
            if share_vertex(block_vertex_ids[i], block_vertex_ids[j]):
                if exclude_vertex_neighbours == 2:
                    return True
                if all_beams_intact(beams_i, beam_intact):
                    if all_beams_intact(block_beams[j], beam_intact):
                        return True
    return False


@wp.func
def boxes_overlap(lo_a: wp.vec3, hi_a: wp.vec3, lo_b: wp.vec3, hi_b: wp.vec3) -> bool:
    """Closed-interval overlap of two axis-aligned boxes on all three axes."""
    for k in range(3):
        if lo_a[k] > hi_b[k] or lo_b[k] > hi_a[k]:
            return False
    return True


# ----------------------------------------------------------------------------------------- kernels
@wp.kernel
def block_bounds_kernel(
    # model
    block_rest_position: wp.array(dtype=wp.vec3),
    block_rest_vertices: wp.array(dtype=wp.vec3),
    # state in
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    half_skin: float,
    block_world: wp.array(dtype=wp.int32),
    world_shift: wp.array(dtype=wp.vec3),
    # outputs
    block_lower: wp.array(dtype=wp.vec3),
    block_upper: wp.array(dtype=wp.vec3),
    block_center: wp.array(dtype=wp.vec3),
    block_extent: wp.array(dtype=float),
    max_extent: wp.array(dtype=float),
    build_displacement: wp.array(dtype=wp.vec3),
    build_orientation: wp.array(dtype=wp.quat),
):
    """Expanded world boxes (m) of every block, centroids, extents, and the build snapshot.

    ``block_lower/upper`` (N,) vec3: box of the 4 world vertices minus / plus ``half_skin``;
    ``block_center`` (N,) vec3: the hash-grid point, ``x0 + u`` shifted by its world's
    ``world_shift`` (M,) vec3 (zero for world 0: the worlds lie apart in the grid); ``block_extent`` (N,): largest half-extent of the box
    from the centroid; ``max_extent[0]`` gets the maximum by ``atomic_max`` (zero it first);
    ``build_displacement`` / ``build_orientation`` (N,): copies of ``u`` and ``q``.
    """
    i = wp.tid()
    u = block_displacement[i]
    q = block_orientation[i]
    c = block_rest_position[i] + u
    v = c + wp.quat_rotate(q, block_rest_vertices[4 * i])
    lo = v
    hi = v
    for k in range(1, 4):
        v = c + wp.quat_rotate(q, block_rest_vertices[4 * i + k])
        lo = wp.min(lo, v)
        hi = wp.max(hi, v)
    hs = wp.vec3(half_skin, half_skin, half_skin)
    lo = lo - hs
    hi = hi + hs
    d = wp.max(hi - c, c - lo)
    e = wp.max(d[0], wp.max(d[1], d[2]))
    block_lower[i] = lo
    block_upper[i] = hi
    block_center[i] = c + world_shift[block_world[i]]
    block_extent[i] = e
    wp.atomic_max(max_extent, 0, e)
    build_displacement[i] = u
    build_orientation[i] = q


@wp.kernel
def candidate_kernel(
    # model
    block_grain: wp.array(dtype=wp.int32),
    block_world: wp.array(dtype=wp.int32),
    block_vertex_ids: wp.array(dtype=wp.vec4i),
    block_beams: wp.array(dtype=wp.vec4i),
    beam_blocks: wp.array(dtype=wp.vec2i),
    # state in
    beam_intact: wp.array(dtype=wp.int32),
    # broad-phase data
    grid: wp.uint64,
    block_lower: wp.array(dtype=wp.vec3),
    block_upper: wp.array(dtype=wp.vec3),
    block_center: wp.array(dtype=wp.vec3),
    block_extent: wp.array(dtype=float),
    max_extent: wp.array(dtype=float),
    exclude_vertex_neighbours: int,
    block_fragment: wp.array(dtype=wp.int32),
    mode: int,
    candidate_start: wp.array(dtype=wp.int32),
    # outputs
    candidate_block: wp.array(dtype=wp.int32),
    candidate_owner: wp.array(dtype=wp.int32),
    candidate_count: wp.array(dtype=wp.int32),
    counters: wp.array(dtype=wp.int32),
):
    """Partners ``j > i`` of block ``i``: counted (``mode`` :data:`COUNT_PASS`) or written in ascending
    order to ``candidate_block[candidate_start[i] ..]`` with ``candidate_owner = i`` (:data:`FILL_PASS`).

    Counting pass: ``candidate_count`` (N,) int32 <- partner counts; ``counters`` (3,) int32, zeroed
    before the launch: ``[MAX_NEEDED]`` raised to the largest count, ``[TOTAL]`` += counts.
    Fill pass: reads ``candidate_count`` (the exclusive scan of which is ``candidate_start``) and
    finds the same partners (same tests on the same data); it never writes past a block's range.
    """
    i = wp.tid()
    c = block_center[i]
    lo_i = block_lower[i]
    hi_i = block_upper[i]
    r = block_extent[i] + max_extent[0]
    cmax = wp.max(wp.abs(c[0]), wp.max(wp.abs(c[1]), wp.abs(c[2])))
    r = r + QUERY_MARGIN * (r + cmax)
    base = int(0)
    limit = int(0)
    if mode == FILL_PASS:
        base = candidate_start[i]
        limit = candidate_count[i]
        if limit == 0:
            return
    count = int(0)
    world = block_world[i]
    query = wp.hash_grid_query(grid, c, r)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j > i and block_world[j] == world:  # no contact across worlds
            if boxes_overlap(lo_i, hi_i, block_lower[j], block_upper[j]):
                if not pair_excluded(
                    i,
                    j,
                    block_grain,
                    block_vertex_ids,
                    block_beams,
                    beam_blocks,
                    beam_intact,
                    exclude_vertex_neighbours,
                    block_fragment,
                ):
                    if mode == FILL_PASS:
                        if count < limit:
                            # insertion into the sorted range
                            s = count
                            while s > 0:
                                prev = candidate_block[base + s - 1]
                                if prev < j:
                                    break
                                candidate_block[base + s] = prev
                                s -= 1
                            candidate_block[base + s] = j
                            candidate_owner[base + count] = i
                    count += 1
    if mode == COUNT_PASS:
        candidate_count[i] = count
        if count > 0:
            wp.atomic_max(counters, MAX_NEEDED, count)
            wp.atomic_add(counters, TOTAL, count)


@wp.kernel
def motion_kernel(
    # model
    block_radius: wp.array(dtype=float),
    # state in
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    # broad-phase data
    build_displacement: wp.array(dtype=wp.vec3),
    build_orientation: wp.array(dtype=wp.quat),
    # outputs
    watch: wp.array(dtype=float),
):
    """Raise ``watch[0]`` (m) to an upper bound of the largest vertex motion of any block since the build:
    ``|u - u_build| + 2 |vec(q q_build^-1)| r`` (translation plus rotation chord)."""
    i = wp.tid()
    du = block_displacement[i] - build_displacement[i]
    dq = block_orientation[i] * wp.quat_inverse(build_orientation[i])
    s = wp.length(wp.vec3(dq[0], dq[1], dq[2]))
    bound = wp.length(du) + 2.0 * s * block_radius[i]
    wp.atomic_max(watch, 0, bound)


@wp.kernel
def beam_change_kernel(
    # state in
    beam_intact: wp.array(dtype=wp.int32),
    # broad-phase data
    build_beam_intact: wp.array(dtype=wp.int32),
    # outputs
    watch: wp.array(dtype=float),
):
    """Set ``watch[1] = 1`` when any beam's intact flag differs from its value at the build."""
    b = wp.tid()
    if beam_intact[b] != build_beam_intact[b]:
        watch[1] = 1.0


# --------------------------------------------------------------------------------------- launchers
def launch_block_bounds(model, state, broad):
    """Compute the boxes of ``state``'s blocks expanded by half the skin and the build snapshot into
    ``broad`` (a :class:`granwarp.broad_phase.BroadPhase`; its ``max_extent`` must be zeroed)."""
    if model.block_count == 0:
        return
    wp.launch(
        block_bounds_kernel,
        dim=model.block_count,
        inputs=[
            model.block_rest_position,
            model.block_rest_vertices,
            state.block_displacement,
            state.block_orientation,
            float(0.5 * broad.skin),
            model.block_world,
            broad.world_shift,
        ],
        outputs=[
            broad.block_lower,
            broad.block_upper,
            broad.block_center,
            broad.block_extent,
            broad.max_extent,
            broad.build_displacement,
            broad.build_orientation,
        ],
        device=model.device,
    )


def launch_candidates(model, broad, beam_intact, mode):
    """One pass (``mode``: COUNT_PASS or FILL_PASS) of :func:`candidate_kernel` over the boxes of
    ``broad`` (a :class:`granwarp.broad_phase.BroadPhase`, whose ``counters`` are zeroed before a
    counting pass) with the beam flags ``beam_intact`` (B,) int32."""
    if model.block_count == 0:
        return
    wp.launch(
        candidate_kernel,
        dim=model.block_count,
        inputs=[
            model.block_grain,
            model.block_world,
            broad.block_vertex_ids,
            broad.block_beams,
            model.beam_blocks,
            beam_intact,
            broad.grid.id,
            broad.block_lower,
            broad.block_upper,
            broad.block_center,
            broad.block_extent,
            broad.max_extent,
            int(broad.exclude_vertex_neighbours),
            broad.block_fragment,
            int(mode),
            broad.candidate_start,
        ],
        outputs=[broad.candidate_block, broad.candidate_owner, broad.candidate_count, broad.counters],
        device=model.device,
    )


@wp.kernel
def fragment_init_kernel(label: wp.array(dtype=wp.int32)):
    i = wp.tid()
    label[i] = i


@wp.kernel
def fragment_hook_kernel(
    beam_blocks: wp.array(dtype=wp.vec2i),
    beam_intact: wp.array(dtype=wp.int32),
    label: wp.array(dtype=wp.int32),
    changed: wp.array(dtype=wp.int32),
):
    """Hook the larger of the two end labels of every intact beam onto the smaller."""
    b = wp.tid()
    if beam_intact[b] == 0:
        return
    e = beam_blocks[b]
    la = label[e[0]]
    lb = label[e[1]]
    if la != lb:
        wp.atomic_min(label, wp.max(la, lb), wp.min(la, lb))
        changed[0] = 1


@wp.kernel
def fragment_jump_kernel(label: wp.array(dtype=wp.int32), changed: wp.array(dtype=wp.int32)):
    """Pointer jumping: ``label[i] <- label[label[i]]``."""
    i = wp.tid()
    l = label[i]
    ll = label[l]
    if ll != l:
        label[i] = ll
        changed[0] = 1


def launch_fragment_labels(model, beam_intact, label, changed):
    """``label`` (N,) int32 <- fragment label of every block: the smallest block index of its set of
    blocks connected over intact beams (hooking plus pointer jumping, repeated until nothing changes:
    one host read per round, a handful of rounds; build time only)."""
    n = model.block_count
    if n == 0:
        return
    wp.launch(fragment_init_kernel, dim=n, inputs=[], outputs=[label], device=model.device)
    if model.beam_count == 0:
        return
    while True:
        changed.zero_()
        wp.launch(fragment_hook_kernel, dim=model.beam_count, inputs=[model.beam_blocks, beam_intact], outputs=[label, changed], device=model.device)
        wp.launch(fragment_jump_kernel, dim=n, inputs=[], outputs=[label, changed], device=model.device)
        if changed.numpy()[0] == 0:
            return


def launch_motion(model, state, broad):
    """Raise ``broad.watch[0]`` to the motion bound of ``state`` since the build (capturable)."""
    if model.block_count == 0:
        return
    launch(
        motion_kernel,
        dim=model.block_count,
        inputs=[model.block_radius, state.block_displacement, state.block_orientation, broad.build_displacement, broad.build_orientation],
        outputs=[broad.watch],
        device=model.device,
    )


def launch_beam_change(model, state, broad):
    """Set ``broad.watch[1]`` when a beam of ``state`` broke since the build (capturable)."""
    if model.beam_count == 0:
        return
    launch(
        beam_change_kernel,
        dim=model.beam_count,
        inputs=[state.beam_intact, broad.build_beam_intact],
        outputs=[broad.watch],
        device=model.device,
    )


@wp.kernel
def freeze_kernel(watch: wp.array(dtype=float), half_skin: float, world_active: wp.array(dtype=wp.int32), world_frozen: wp.array(dtype=wp.int32)):
    """One thread per world: once some vertex may have moved more than half the skin since the build
    (``watch[0]``), the candidate list may miss a contact: a world that steps stops stepping
    (``world_active`` 0) and is marked frozen until the next build thaws it."""
    w = wp.tid()
    if watch[0] > half_skin and world_active[w] != 0:
        world_active[w] = 0
        world_frozen[w] = 1


@wp.kernel
def thaw_kernel(world_active: wp.array(dtype=wp.int32), world_frozen: wp.array(dtype=wp.int32)):
    """One thread per world: a world frozen by :func:`freeze_kernel` steps again."""
    w = wp.tid()
    if world_frozen[w] != 0:
        world_active[w] = 1
        world_frozen[w] = 0


def launch_freeze(model, state, broad):
    """Freeze every world of ``state`` that steps once ``broad.watch[0]`` passed half the skin
    (capturable; the step's first stage, after :func:`launch_motion` of the same state)."""
    launch(freeze_kernel, dim=model.world_count, inputs=[broad.watch, 0.5 * broad.skin], outputs=[state.world_active, broad.world_frozen], device=model.device)


def launch_thaw(model, state, broad):
    """Let the worlds of ``state`` that :func:`launch_freeze` froze step again (after a build)."""
    wp.launch(thaw_kernel, dim=model.world_count, inputs=[], outputs=[state.world_active, broad.world_frozen], device=model.device)
