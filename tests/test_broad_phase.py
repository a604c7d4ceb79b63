"""Tests for the block-block broad phase (granwarp.broad_phase, granwarp.kernels.broad_phase)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import warp as wp

from granwarp.broad_phase import BroadPhase, block_beam_table
from granwarp.builder import Material, ModelBuilder
from granwarp.errors import ConfigError, GranwarpError

devices = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() else [])


# ----------------------------------------------------------------------------------
# Scenes
# ----------------------------------------------------------------------------------

REGULAR_TET = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]) / np.sqrt(3.0)


def random_rotations(rng, n):
    """(n, 3, 3) uniformly random rotation matrices."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    return quat_to_matrix(q)


def quat_to_matrix(q):
    """(n, 4) unit quaternions (x, y, z, w) -> (n, 3, 3) rotation matrices (float64)."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def random_cloud(n, box, seed, size_range=(0.3, 1.5)):
    """``n`` randomly rotated, scaled and jittered regular tets (radius in ``size_range``, m) with
    centroids uniform in a cube of side ``box``; each its own grain. Returns points, tets, grains."""
    rng = np.random.default_rng(seed)
    scale = rng.uniform(*size_range, size=n)
    shape = REGULAR_TET[None] + rng.uniform(-0.15, 0.15, size=(n, 4, 3))
    rel = np.einsum("nij,nkj->nki", random_rotations(rng, n), shape) * scale[:, None, None]
    centers = rng.uniform(0.0, box, size=(n, 3))
    points = (centers[:, None, :] + rel).reshape(-1, 3)
    return points, np.arange(4 * n).reshape(n, 4), np.arange(n)


def cube_mesh(nx, ny, nz, h=1.0):
    """Structured conforming tet mesh of an ``nx * ny * nz`` grid of cubes of side ``h``, each cube
    split into the 6 Kuhn tets along its main diagonal. Returns points (P, 3) and tets (T, 4)."""
    g = [np.arange(k + 1) * h for k in (nx, ny, nz)]
    X, Y, Z = np.meshgrid(*g, indexing="ij")
    points = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)

    def vid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    I, J, K = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"))
    tets = []
    for perm in itertools.permutations(range(3)):
        corner = [np.zeros(3, dtype=int)]
        for axis in perm:
            step = corner[-1].copy()
            step[axis] += 1
            corner.append(step)
        tets.append(np.stack([vid(I + c[0], J + c[1], K + c[2]) for c in corner], axis=1))
    return points, np.concatenate(tets)


def make_model(points, tets, grains, device):
    b = ModelBuilder(Material())
    b.add_grains(points, tets, grains)
    return b.finalize(device)


class ModelCache:
    """One model per device for a scene (finalize is not cheap; the broad phase never alters a model)."""

    def __init__(self, scene):
        self.scene = scene
        self.models = {}

    def __call__(self, device):
        if device not in self.models:
            self.models[device] = make_model(*self.scene, device)
        return self.models[device]


# ----------------------------------------------------------------------------------
# Brute-force references (numpy)
# ----------------------------------------------------------------------------------


def rest_boxes_f32(model, half_skin):
    """Expanded boxes of the rest configuration computed in float32 exactly as on the device
    (``x0 + 0 + v`` with identity rotation is exact, then min / max and -/+ half skin)."""
    c = model.block_rest_position.numpy()
    v = c[:, None, :] + model.block_rest_vertices.numpy().reshape(-1, 4, 3)
    hs = np.float32(half_skin)
    return v.min(axis=1) - hs, v.max(axis=1) + hs


def posed_vertices_f64(model, displacement, orientation):
    """World vertices (N, 4, 3) in float64 for a pose (displacements (N, 3), quaternions (N, 4))."""
    h = model.host
    R = quat_to_matrix(orientation)
    return (h["block_rest_position"] + displacement)[:, None, :] + np.einsum("nij,nkj->nki", R, h["block_rest_vertices"])


def brute_pairs(lo, hi, chunk=256):
    """All pairs i < j whose closed boxes overlap on every axis (chunked all-pairs test)."""
    n = len(lo)
    out = []
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        ok = np.ones((e - s, n - s), dtype=bool)
        for k in range(3):
            ok &= lo[s:e, None, k] <= hi[None, s:, k]
            ok &= lo[None, s:, k] <= hi[s:e, None, k]
        ok &= np.arange(s, n)[None, :] > np.arange(s, e)[:, None]
        ii, jj = np.nonzero(ok)
        out.append(np.stack([ii + s, jj + s], axis=1))
    pairs = np.concatenate(out).astype(np.int64) if out else np.zeros((0, 2), np.int64)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def apply_exclusions(model, pairs, beam_intact, vertex_rule):
    """Drop the excluded pairs: (a) joined by an intact beam, (b) same grain, a shared rest-mesh vertex
    and no broken beam on either block. Written with set membership, not the device's beam table."""
    h = model.host
    n = model.block_count
    bb = np.sort(np.asarray(h["beam_blocks"], dtype=np.int64).reshape(-1, 2), axis=1)
    intact = np.asarray(beam_intact).astype(bool)
    i, j = pairs[:, 0], pairs[:, 1]
    keep = ~np.isin(i * n + j, bb[intact, 0] * n + bb[intact, 1])
    if vertex_rule:
        tets = np.asarray(h["tets"])
        share = (tets[i][:, :, None] == tets[j][:, None, :]).any(axis=(1, 2))
        damaged = np.zeros(n, dtype=bool)
        damaged[bb[~intact].ravel()] = True
        same = h["block_grain"][i] == h["block_grain"][j]
        keep &= ~(same & share & ~damaged[i] & ~damaged[j])
    return pairs[keep]


def as_set(pairs):
    return set(map(tuple, np.asarray(pairs).tolist()))


def check_slots(bp):
    """Compact list: ``candidate_start`` is the exclusive scan of the counts and ends with ``total``
    (at most the capacity); each block's range holds ascending partners j > i and its owner i."""
    n = bp.model.block_count
    blocks = bp.candidate_block.numpy()
    owner = bp.candidate_owner.numpy()
    start = bp.candidate_start.numpy()
    count = bp.candidate_count.numpy()
    assert count.sum() == bp.total == start[n] <= bp.capacity == len(blocks) == len(owner)
    np.testing.assert_array_equal(start, np.concatenate([[0], np.cumsum(count)]))
    assert bp.max_candidates == count.max(initial=0)
    np.testing.assert_array_equal(owner[: bp.total], np.repeat(np.arange(n), count))
    for i in np.flatnonzero(count)[:200]:
        row = blocks[start[i] : start[i + 1]]
        assert np.all(row > i) and np.all(np.diff(row) > 0)


# ----------------------------------------------------------------------------------
# Tests
# ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cloud():
    """10^4 random tets in a 16 m box: many overlaps (each its own grain, no beams)."""
    return ModelCache(random_cloud(10_000, 16.0, seed=1, size_range=(0.2, 0.8)))


@pytest.mark.parametrize("device", devices)
def test_random_cloud_matches_brute_force(cloud, device):
    """Check that a build at rest finds exactly the pairs of an all-pairs box test with the same skin."""
    model = cloud(device)
    bp = BroadPhase(model)
    total = bp.build(model.state())
    ref = brute_pairs(*rest_boxes_f32(model, 0.5 * bp.skin))
    got = bp.candidate_pairs()
    assert len(ref) > 20_000  # a dense scene
    assert total == len(ref)
    np.testing.assert_array_equal(got, ref)
    check_slots(bp)


@pytest.mark.parametrize("device", devices)
def test_random_cloud_posed_matches_brute_force(cloud, device):
    """Check that a build from a displaced and rotated state agrees with a float64 all-pairs test:
    every pair that overlaps by more than a float32 tolerance is found, none that is clearly apart."""
    model = cloud(device)
    n = model.block_count
    rng = np.random.default_rng(2)
    u = rng.uniform(-0.3, 0.3, size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    state = model.state()
    state.block_displacement.assign(u.astype(np.float32))
    state.block_orientation.assign(q.astype(np.float32))
    skin = 0.05
    bp = BroadPhase(model, skin=skin)
    bp.build(state)
    v = posed_vertices_f64(model, u.astype(np.float32).astype(np.float64), q.astype(np.float32).astype(np.float64))
    lo, hi = v.min(axis=1) - 0.5 * skin, v.max(axis=1) + 0.5 * skin
    tol = 1.0e-4
    sure = as_set(brute_pairs(lo + tol, hi - tol))
    possible = as_set(brute_pairs(lo - tol, hi + tol))
    got = as_set(bp.candidate_pairs())
    assert len(sure) > 10_000
    assert sure <= got <= possible
    check_slots(bp)


@pytest.fixture(scope="module")
def grain_mesh():
    """An 8 x 8 x 8 cube mesh (3072 tets); the half x >= 4 is grain 1, the rest grain 0, so the
    blocks along the split share vertices but belong to different grains (no beams between them)."""
    points, tets = cube_mesh(8, 8, 8)
    centroid_x = points[tets][:, :, 0].mean(axis=1)
    return ModelCache((points, tets, (centroid_x >= 4.0).astype(np.int64)))


@pytest.mark.parametrize("device", devices)
@pytest.mark.parametrize("vertex_rule", [True, False])
def test_grain_mesh_exclusions_match_reference(grain_mesh, device, vertex_rule):
    """Check that with some beams broken the candidates equal the all-pairs test minus the pairs
    excluded by intact beams and (when enabled) by the vertex-neighbour rule."""
    model = grain_mesh(device)
    assert model.beam_count > 5_000
    rng = np.random.default_rng(3)
    intact = (rng.random(model.beam_count) > 0.1).astype(np.int32)
    state = model.state()
    state.beam_intact.assign(intact)
    bp = BroadPhase(model, skin=0.02, exclude_vertex_neighbours=vertex_rule)
    bp.build(state)
    boxes = rest_boxes_f32(model, 0.5 * bp.skin)
    ref = apply_exclusions(model, brute_pairs(*boxes), intact, vertex_rule)
    np.testing.assert_array_equal(bp.candidate_pairs(), ref)
    check_slots(bp)

    # with every beam intact, rule (a) leaves out all beam pairs; rule (b) most neighbours
    full = model.state()
    bp.build(full)
    ref_full = apply_exclusions(model, brute_pairs(*boxes), np.ones(model.beam_count), vertex_rule)
    np.testing.assert_array_equal(bp.candidate_pairs(), ref_full)
    all_pairs = brute_pairs(*boxes)
    assert len(ref_full) <= len(all_pairs) - model.beam_count
    assert len(ref_full) < len(ref)  # breaking beams adds candidates


@pytest.mark.parametrize("device", devices)
def test_vertex_rule_removes_intact_neighbours(grain_mesh, device):
    """Check that inside an intact grain rule (b) leaves only pairs that share no vertex, or that
    straddle the grain boundary."""
    model = grain_mesh(device)
    bp = BroadPhase(model, skin=0.02)
    bp.build(model.state())
    pairs = bp.candidate_pairs()
    tets = model.host["tets"]
    grain = model.host["block_grain"]
    share = (tets[pairs[:, 0]][:, :, None] == tets[pairs[:, 1]][:, None, :]).any(axis=(1, 2))
    same = grain[pairs[:, 0]] == grain[pairs[:, 1]]
    assert not np.any(share & same)
    assert np.any(share & ~same)  # neighbours across the grain split stay candidates


@pytest.mark.parametrize("device", devices)
def test_overflow_grows_capacity(cloud, device):
    """Check that a capacity too small for the pairs grows once, geometrically, to fit them with a
    margin, and the result is exact."""
    model = cloud(device)
    bp = BroadPhase(model, max_candidates=1)
    assert bp.capacity == model.block_count
    bp.build(model.state())
    ref = brute_pairs(*rest_boxes_f32(model, 0.5 * bp.skin))
    needed = np.bincount(ref[:, 0], minlength=model.block_count).max()
    assert len(ref) > model.block_count
    assert bp.grow_count == 1
    assert bp.capacity == max(int(np.ceil(1.5 * model.block_count)), int(np.ceil(1.25 * len(ref))))
    assert bp.max_candidates == needed
    assert bp.overflow.numpy()[0] == 0
    np.testing.assert_array_equal(bp.candidate_pairs(), ref)
    check_slots(bp)
    # a second build neither grows nor changes anything
    first = bp.candidate_block.numpy().copy(), bp.candidate_owner.numpy().copy(), bp.candidate_start.numpy().copy()
    bp.build(model.state())
    assert bp.grow_count == 1
    for a, b in zip((bp.candidate_block, bp.candidate_owner, bp.candidate_start), first):
        np.testing.assert_array_equal(a.numpy(), b)


@pytest.fixture(scope="module")
def small_cloud():
    """500 random tets in a 6 m box."""
    return ModelCache(random_cloud(500, 6.0, seed=4))


@pytest.mark.parametrize("device", devices)
def test_motion_bound_triggers_beyond_half_skin(small_cloud, device):
    """Check that the motion check stays quiet below skin/2 (translation, rotation, both) and fires
    above it, keeps firing until the next build, and resets there."""
    model = small_cloud(device)
    skin = 0.1
    bp = BroadPhase(model, skin=skin)
    state = model.state()
    bp.build(state)
    assert not bp.motion_exceeded(state)
    n = model.block_count
    k = 123
    radius = model.block_radius.numpy()[k]

    def pose(shift=0.0, angle=0.0):
        u = np.zeros((n, 3), np.float32)
        u[k] = shift * np.array([0.6, -0.8, 0.0])
        q = np.zeros((n, 4), np.float32)
        q[:, 3] = 1.0
        axis = np.array([1.0, 2.0, 2.0]) / 3.0
        q[k, :3] = np.sin(0.5 * angle) * axis
        q[k, 3] = np.cos(0.5 * angle)
        s = model.state()
        s.block_displacement.assign(u)
        s.block_orientation.assign(q)
        return s

    def angle_for(chord):  # rotation whose vertex chord 2 sin(a/2) r equals ``chord``
        return 2.0 * np.arcsin(chord / (2.0 * radius))

    assert not bp.motion_exceeded(pose(shift=0.49 * skin))
    assert not bp.motion_exceeded(pose(angle=angle_for(0.49 * skin)))
    assert not bp.motion_exceeded(pose(shift=0.24 * skin, angle=angle_for(0.24 * skin)))
    assert bp.read_watch()[0] == pytest.approx(0.49 * skin, rel=1e-3)
    assert bp.motion_exceeded(pose(shift=0.51 * skin))
    # the maximum sticks until the next build, even when the block comes back
    assert bp.motion_exceeded(state)
    assert bp.needs_rebuild()
    bp.build(state)
    assert not bp.needs_rebuild()
    assert bp.motion_exceeded(pose(angle=angle_for(0.51 * skin)))
    bp.build(state)
    assert bp.motion_exceeded(pose(shift=0.26 * skin, angle=angle_for(0.26 * skin)))
    # the motion is measured from the last build's pose
    moved = pose(shift=0.51 * skin)
    bp.build(moved)
    assert not bp.motion_exceeded(moved)
    assert not bp.motion_exceeded(pose(shift=0.9 * skin))


@pytest.mark.parametrize("device", devices)
def test_list_covers_contacts_within_skin(small_cloud, device):
    """Check the Verlet guarantee: after moving every block by less than skin/2 (translation plus
    rotation), every pair whose current boxes overlap is in the list built before the motion."""
    model = small_cloud(device)
    n = model.block_count
    skin = 0.2
    bp = BroadPhase(model, skin=skin)
    bp.build(model.state())
    listed = as_set(bp.candidate_pairs())
    rng = np.random.default_rng(5)
    radius = model.host["block_rest_vertices"]
    radius = np.linalg.norm(radius, axis=2).max(axis=1)
    d = rng.normal(size=(n, 3))
    u = 0.2 * skin * d / np.linalg.norm(d, axis=1)[:, None]
    angle = np.minimum(2.0 * np.arcsin(np.minimum(0.2 * skin / (2.0 * radius), 1.0)), np.pi)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    q = np.concatenate([np.sin(0.5 * angle)[:, None] * axis, np.cos(0.5 * angle)[:, None]], axis=1)
    state = model.state()
    state.block_displacement.assign(u.astype(np.float32))
    state.block_orientation.assign(q.astype(np.float32))
    assert not bp.motion_exceeded(state)
    v = posed_vertices_f64(model, u, q)
    touching = as_set(brute_pairs(v.min(axis=1), v.max(axis=1)))
    assert len(touching) > 500
    assert touching <= listed


@pytest.mark.parametrize("device", devices)
def test_beam_break_is_reported(grain_mesh, device):
    """Check that a beam breaking after the build raises the beam-change flag (and not the motion
    flag), and that a build with the new flags clears it and lists the newly free pair."""
    model = grain_mesh(device)
    bp = BroadPhase(model, skin=0.02)
    state = model.state()
    bp.build(state)
    bp.launch_motion(state)
    assert bp.read_watch() == (0.0, False)
    intact = np.ones(model.beam_count, np.int32)
    intact[7] = 0
    state.beam_intact.assign(intact)
    bp.launch_motion(state)
    assert bp.beams_changed() and not bp.needs_rebuild()
    i, j = sorted(model.host["beam_blocks"][7])
    assert (i, j) not in as_set(bp.candidate_pairs())
    bp.rebuild(model, state)
    assert not bp.beams_changed()
    assert (i, j) in as_set(bp.candidate_pairs())
    # the exclusions can also be built with other beam flags than the state's
    bp.build(model.state(), beam_intact=state.beam_intact)
    assert (i, j) in as_set(bp.candidate_pairs())


def test_block_beam_table():
    """Check the per-block beam table (padding, order) and the error for a block with 5 beams."""
    table = block_beam_table(np.array([[0, 1], [1, 2], [0, 2]]), 4)
    np.testing.assert_array_equal(table, [[0, 2, -1, -1], [0, 1, -1, -1], [1, 2, -1, -1], [-1, -1, -1, -1]])
    with pytest.raises(GranwarpError, match="block 0 has 5 beams"):
        block_beam_table(np.array([[0, k] for k in range(1, 6)]), 6)


def test_rejects_bad_arguments(small_cloud):
    """Check that a negative skin and a non-positive max_candidates are refused by name."""
    model = small_cloud("cpu")
    with pytest.raises(ConfigError, match="skin"):
        BroadPhase(model, skin=-1.0)
    with pytest.raises(ConfigError, match="max_candidates"):
        BroadPhase(model, max_candidates=0)
    with pytest.raises(GranwarpError, match="model"):
        BroadPhase(model).rebuild(make_model(*small_cloud.scene, "cpu"), model.state())


@pytest.mark.parametrize("device", devices)
def test_fragment_mode_matches_reference(grain_mesh, device):
    """Check that in fragment mode (3) the candidates are the all-pairs box overlaps minus the pairs
    of one fragment (components over intact beams, computed independently in numpy), except the two
    tets of a broken beam, which stay candidates; and that the device labels equal the reference."""
    from granwarp.fragments import connected_components

    model = grain_mesh(device)
    rng = np.random.default_rng(11)
    intact = (rng.random(model.beam_count) > 0.45).astype(np.int32)  # enough breaks to split pieces off
    state = model.state()
    state.beam_intact.assign(intact)
    bp = BroadPhase(model, skin=0.02, exclude_vertex_neighbours=3)
    bp.build(state)
    beams = np.asarray(model.host["beam_blocks"], dtype=np.int64)
    labels = connected_components(model.block_count, beams, intact.astype(bool))
    device_labels = bp.block_fragment.numpy()
    # same partition: a device label is the smallest block of its fragment
    np.testing.assert_array_equal(labels[device_labels], labels)
    first = np.full(labels.max() + 1, model.block_count)
    np.minimum.at(first, labels, np.arange(model.block_count))
    np.testing.assert_array_equal(device_labels, first[labels])
    assert labels.max() > 2, "the test needs several fragments"

    pairs = brute_pairs(*rest_boxes_f32(model, 0.5 * bp.skin))
    n = model.block_count
    key = np.sort(beams, axis=1) @ np.array([n, 1])
    broken_key = key[intact == 0]
    same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
    across_crack = np.isin(pairs[:, 0] * n + pairs[:, 1], broken_key)
    ref = pairs[~same | across_crack]
    np.testing.assert_array_equal(bp.candidate_pairs(), ref)
    assert across_crack.any() and (~same).any()


@pytest.mark.parametrize("device", devices)
def test_history_follows_pairs_across_rebuilds(small_cloud, device):
    """Check that a rebuild from a moved state (other pairs, same capacity, then a grown capacity)
    carries each pair's history and offset by key and gives new pairs offset -1."""
    from granwarp.contacts import Contacts

    model = small_cloud(device)
    n = model.block_count
    contacts = Contacts(model, skin=0.05)
    state = model.state()
    contacts.build(state)
    broad = contacts.broad

    def tag():
        """Give every listed pair a history and offset derived from its key; return key -> value."""
        pairs = np.stack([broad.candidate_owner.numpy(), broad.candidate_block.numpy()], axis=1)[: broad.total]
        vals = (pairs[:, 0] * 1000 + pairs[:, 1]).astype(np.float32)
        h = np.zeros((broad.capacity, 3), np.float32)
        o = np.full(broad.capacity, -1.0, np.float32)
        h[: broad.total, 0], o[: broad.total] = vals, vals
        contacts.history.assign(h)
        contacts.offset.assign(o)
        return dict(zip(map(tuple, pairs.tolist()), vals.tolist()))

    rng = np.random.default_rng(7)
    for shrink in (False, True):
        before = tag()
        version = contacts.layout_version
        if shrink:  # pull every block towards the centre: many more pairs, the capacity grows
            x0 = model.block_rest_position.numpy()
            u = -0.5 * (x0 - x0.mean(axis=0))
        else:
            u = rng.uniform(-0.2, 0.2, size=(n, 3))
        state.block_displacement.assign(u.astype(np.float32))
        contacts.build(state)
        assert (contacts.layout_version != version) == shrink
        assert len(contacts.history) == len(contacts.offset) == broad.capacity >= broad.total
        check_slots(broad)
        pairs = np.stack([broad.candidate_owner.numpy(), broad.candidate_block.numpy()], axis=1)[: broad.total]
        h, o = contacts.history.numpy()[: broad.total], contacts.offset.numpy()[: broad.total]
        kept = 0
        for (i, j), hx, ox in zip(pairs.tolist(), h[:, 0].tolist(), o.tolist()):
            if (i, j) in before:
                assert hx == ox == before[(i, j)]
                kept += 1
            else:
                assert hx == 0.0 and ox == -1.0
        assert 0 < kept < broad.total


def _approaching_tets(device, speed):
    """Two 5 mm tets face to face across 20 um, approaching at ``speed`` m/s each (no gravity,
    unbreakable), and their contacts built."""
    from granwarp.contacts import Contacts

    s = 0.005
    left = np.array([[0.0, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, s], [-s, s / 3, s / 3]])
    left[:, 0] -= 1.0e-5
    right = left * [-1.0, 1.0, 1.0]
    b = ModelBuilder(Material(unbreakable=True, restitution=0.5), gravity=(0.0, 0.0, 0.0))
    b.add_grains(np.vstack([left, right]), [[0, 1, 2, 3], [4, 5, 6, 7]], [0, 1], velocity=[[speed, 0.0, 0.0], [-speed, 0.0, 0.0]])
    model = b.finalize(device)
    state = model.state()
    contacts = Contacts(model)
    contacts.build(state)
    return model, state, contacts


@pytest.mark.parametrize("device", devices)
def test_a_step_past_half_the_skin_freezes_the_worlds_until_the_next_build(device):
    """Check that a step whose start state has a vertex more than half the skin from where the last
    build saw it changes nothing, counts no step and freezes the world, that the next build lets it
    step again, and that a step within the skin runs."""
    from granwarp.solver import Solver

    model, state, contacts = _approaching_tets(device, 0.5)
    solver, control = Solver(model), model.control()
    dt = 0.5 * model.dt_critical
    solver.step(state, state, control, contacts, dt)
    assert state.step_counter.numpy()[0] == 1 and state.world_active.numpy()[0] == 1
    u = state.block_displacement.numpy().copy()
    u[0, 1] += 0.51 * contacts.broad.skin
    state.block_displacement.assign(u)
    before = {name: getattr(state, name).numpy().copy() for name in state.array_names}
    for _ in range(3):
        solver.step(state, state, control, contacts, dt)
    assert contacts.broad.world_frozen.numpy()[0] == 1
    for name in state.array_names:
        want = before[name].copy()
        if name == "world_active":
            want[:] = 0
        np.testing.assert_array_equal(getattr(state, name).numpy(), want, err_msg=name)
    contacts.build(state)
    assert state.world_active.numpy()[0] == 1 and contacts.broad.world_frozen.numpy()[0] == 0
    solver.step(state, state, control, contacts, dt)
    assert state.step_counter.numpy()[0] == 2
    assert not np.array_equal(state.block_displacement.numpy(), u)


@pytest.mark.parametrize("device", devices)
def test_long_chunks_that_freeze_give_the_run_of_short_chunks(device):
    """Check that stepping two approaching tets through their impact in chunks of 4000 steps, with a
    rebuild only after each chunk (the skin watch freezes the world mid-chunk, the build thaws it),
    gives bit for bit the state of stepping with a rebuild check after every step, at the same count
    of steps taken."""
    from granwarp.solver import Solver

    steps = 12000
    runs = []
    for chunk in (1, 4000):
        model, state, contacts = _approaching_tets(device, 3.0)
        solver, control = Solver(model), model.control()
        dt = 0.5 * model.dt_critical
        freezes = 0
        while state.step_counter.numpy()[0] < steps:
            for _ in range(min(chunk, steps - int(state.step_counter.numpy()[0]))):
                solver.step(state, state, control, contacts, dt)
            motion, _ = contacts.broad.read_watch()
            freezes += int(contacts.broad.world_frozen.numpy()[0])
            if motion > 0.25 * contacts.broad.skin:
                contacts.build(state)
        runs.append((freezes, {name: getattr(state, name).numpy() for name in state.array_names}))
    assert runs[0][0] == 0 and runs[1][0] >= 2
    assert runs[0][1]["step_counter"][0] == runs[1][1]["step_counter"][0] == steps
    for name, value in runs[0][1].items():
        np.testing.assert_array_equal(runs[1][1][name], value, err_msg=name)
    # the tets met and rebounded: the right one moves right again
    assert runs[0][1]["block_velocity"][1, 0] > 0.0


@pytest.mark.parametrize("device", devices)
def test_a_freeze_leaves_a_stopped_world_stopped(device):
    """Check that in a two-world model the skin watch freezes only the world that still steps, and
    that the build lets that one step again while the world that had stopped stays stopped."""
    from granwarp.contacts import Contacts
    from granwarp.solver import Solver

    s = 0.005
    left = np.array([[0.0, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, s], [-s, s / 3, s / 3]])
    left[:, 0] -= 1.0e-5
    right = left * [-1.0, 1.0, 1.0]
    b = ModelBuilder(Material(unbreakable=True), gravity=(0.0, 0.0, 0.0))
    for w in range(2):
        if w:
            b.begin_world()
        b.add_grains(np.vstack([left, right]), [[0, 1, 2, 3], [4, 5, 6, 7]], [0, 1], velocity=[[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    model = b.finalize(device)
    state, control, solver = model.state(), model.control(), Solver(model)
    contacts = Contacts(model)
    contacts.build(state)
    dt = 0.5 * model.dt_critical
    state.world_active.assign(np.array([1, 0], dtype=np.int32))  # world 1 has stopped
    u = state.block_displacement.numpy().copy()
    u[0, 1] += 0.51 * contacts.broad.skin  # a block of world 0 passes half the skin
    state.block_displacement.assign(u)
    solver.step(state, state, control, contacts, dt)
    np.testing.assert_array_equal(state.world_active.numpy(), [0, 0])
    np.testing.assert_array_equal(contacts.broad.world_frozen.numpy(), [1, 0])
    assert state.step_counter.numpy()[0] == 0
    contacts.build(state)
    np.testing.assert_array_equal(state.world_active.numpy(), [1, 0])
    np.testing.assert_array_equal(contacts.broad.world_frozen.numpy(), [0, 0])
    before = state.block_displacement.numpy().copy()
    solver.step(state, state, control, contacts, dt)
    after = state.block_displacement.numpy()
    assert state.step_counter.numpy()[0] == 1
    assert not np.array_equal(after[:2], before[:2]) and np.array_equal(after[2:], before[2:])
