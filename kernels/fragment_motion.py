"""Rigid-body motion of every fragment, for the contact dashpot (recomputed at the start of each step).

A fragment is a set of blocks connected by intact beams; its label is its smallest block index, its
root (:func:`granwarp.kernels.broad_phase.launch_fragment_labels`, relabelled at every rebuild of the
candidate list; without block contact the grains, ``Model.block_grain_root``). A
:class:`FragmentIndex` numbers the fragments 0..F-1 in the order of their roots (a scan of the root
flags), so that the per-fragment arrays hold F entries, not N: one per grain while the bed is
intact (their capacity grows by 1.5x when fragments no longer fit). Per fragment ``f``:

- ``mass`` (kg, inertial: with mass scaling), ``center`` (m, world centre of mass),
  ``velocity`` (m/s, of the centre), ``angular_velocity`` (rad/s, from the total angular momentum
  about the centre and the fragment's inertia tensor), ``inv_inertia`` (1/(kg m^2), world frame,
  about the centre);
- ``wall_energy`` (J, F x W): the elastic energy stored in the normal springs of the fragment's
  contacts with wall ``k`` (slot ``f W + k``): the sum of ``State.wall_normal_spring[.][0]`` over
  its blocks' pair slots that hold wall ``k``;
- ``contact_energy`` (F,) vec2l, fine and coarse counts of the energy units of :mod:`granwarp.kernels.loads`: the same
  over its contacts with other fragments (summed by the block contact stage's filter pass,
  :mod:`granwarp.kernels.block_contact`, and read by its second pass).

The contact dashpot acts on the fragments' rigid-body velocity at the contact point, not on the
touching block's own velocity (see :mod:`granwarp.kernels.contact_force`): sized on the fragment's
mass, a dashpot on one block has ``c dt / m_block = 2 zeta omega dt sqrt(M / m)``, which grows with
the number of blocks of the grain and passes the explicit limit 2 for fine meshes near the stable
step, while the fragment's velocity moves by only ``c dt / M`` per step.

Moments are taken about the fragment's root block (offsets of a few block sizes, exact in float32)
and shifted to the centre of mass; two launches, one atomic pass over the blocks (16 int64 adds
each) and one pass over the fragments. The sums are fixed point (:mod:`granwarp.kernels.loads`: the
same bits whatever the order of the blocks; units from the model's total mass, twice its largest
grain and a speed bound of 10^4 m/s): mass, first moment, momentum, angular momentum and the six
entries of the inertia about the root (128 B per fragment), and the fragments' pass turns each
fragment's sums into its outputs. The update clears the sums first (memsets). No allocation (once
:meth:`FragmentMotion.fit` has sized the arrays for the index's capacity), no host read: capturable. The launches are recorded once per set of arrays (``wp.launch`` packs its arguments in
Python: 160 us of a 450 us CPU step for a 129-block grain, 55 us recorded).
"""

import numpy as np
import warp as wp

from .launching import run
from .loads import FixedUnits, from_fixed3, from_fixed_energy, to_fixed, to_fixed3, to_fixed_energy, vec2l, vec3l, vec6l
from .wall_contact import slot_wall

wp.set_module_options({"enable_backward": False})


@wp.func
def inverse_spd(a: wp.mat33):
    """Inverse of a symmetric positive-definite 3x3 matrix (an inertia tensor or its inverse), taken
    after scaling by the trace: the float32 determinant of a small block's inverse inertia (about
    h^-15) overflows below 2-3 mm tets and that of its inertia underflows, unscaled."""
    s = 1.0 / wp.trace(a)
    return wp.inverse(a * s) * s


@wp.func
def sym_fixed(a: wp.mat33, scale: wp.float64, overflow: wp.array(dtype=wp.int32), w: int) -> vec6l:
    """The six independent entries (xx, yy, zz, xy, xz, yz) of the symmetric ``a`` in counts."""
    return vec6l(
        to_fixed(wp.float64(a[0, 0]), scale, overflow, w),
        to_fixed(wp.float64(a[1, 1]), scale, overflow, w),
        to_fixed(wp.float64(a[2, 2]), scale, overflow, w),
        to_fixed(wp.float64(0.5 * (a[0, 1] + a[1, 0])), scale, overflow, w),
        to_fixed(wp.float64(0.5 * (a[0, 2] + a[2, 0])), scale, overflow, w),
        to_fixed(wp.float64(0.5 * (a[1, 2] + a[2, 1])), scale, overflow, w),
    )


@wp.kernel
def fragment_accumulate_kernel(
    # model
    block_rest_position: wp.array(dtype=wp.vec3),
    block_inv_mass: wp.array(dtype=float),
    block_inv_inertia: wp.array(dtype=wp.mat33),
    block_world: wp.array(dtype=wp.int32),
    wall_count: int,
    slot_count: int,
    world_units: wp.array(dtype=FixedUnits),
    # fragments
    block_label: wp.array(dtype=wp.int32),
    block_fragment: wp.array(dtype=wp.int32),
    # state in
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    block_velocity: wp.array(dtype=wp.vec3),
    block_angular_momentum: wp.array(dtype=wp.vec3),
    block_wall_slots: wp.array(dtype=wp.int32),
    wall_normal_spring: wp.array(dtype=wp.vec2),
    # outputs (all zero on entry): the fixed-point sums
    mass_sum: wp.array(dtype=wp.int64),
    moment_sum: wp.array(dtype=vec3l),
    momentum_sum: wp.array(dtype=vec3l),
    angular_momentum_sum: wp.array(dtype=vec3l),
    inertia_sum: wp.array(dtype=vec6l),
    wall_energy_sum: wp.array(dtype=vec2l),
    overflow: wp.array(dtype=wp.int32),
):
    """Sum each block's mass, first moment, momentum, angular momentum and inertia about its
    fragment's root block into its fragment's slot, and the elastic energy of its wall contacts."""
    i = wp.tid()
    root = block_label[i]
    f = block_fragment[i]
    w = block_world[i]
    units = world_units[w]
    # offset from the root, from the small displacements first (float32 digits)
    r = (block_rest_position[i] - block_rest_position[root]) + (block_displacement[i] - block_displacement[root])
    m = 1.0 / block_inv_mass[i]
    v = block_velocity[i]
    q = block_orientation[i]
    R = wp.quat_to_matrix(q)
    inertia_world = R * inverse_spd(block_inv_inertia[i]) * wp.transpose(R)  # the model keeps only the inverse
    wp.atomic_add(mass_sum, f, to_fixed(wp.float64(m), units.mass_scale, overflow, w))
    wp.atomic_add(moment_sum, f, to_fixed3(m * r, units.moment_scale, overflow, w))
    wp.atomic_add(momentum_sum, f, to_fixed3(m * v, units.momentum_scale, overflow, w))
    wp.atomic_add(angular_momentum_sum, f, to_fixed3(m * wp.cross(r, v) + block_angular_momentum[i], units.angular_momentum_scale, overflow, w))
    eye = wp.identity(n=3, dtype=float)
    wp.atomic_add(inertia_sum, f, sym_fixed(inertia_world + m * (wp.dot(r, r) * eye - wp.outer(r, r)), units.inertia_scale, overflow, w))

    slots = block_wall_slots[i]
    if slots != 0:
        for s in range(slot_count):
            k = slot_wall(slots, s)
            if k >= 0:
                energy = wall_normal_spring[i * slot_count + s][0]
                if energy > 0.0:
                    wp.atomic_add(wall_energy_sum, f * wall_count + k, to_fixed_energy(wp.float64(energy), units, overflow, w))


@wp.func
def from_fixed(x: wp.int64, unit: wp.float64) -> float:
    """A sum back in float32 (``unit``: the value of one count)."""
    return float(wp.float64(x) * unit)


@wp.kernel
def fragment_finalize_kernel(
    block_rest_position: wp.array(dtype=wp.vec3),
    block_world: wp.array(dtype=wp.int32),
    wall_count: int,
    world_units: wp.array(dtype=FixedUnits),
    fragment_root: wp.array(dtype=wp.int32),
    fragment_count: wp.array(dtype=wp.int32),
    block_displacement: wp.array(dtype=wp.vec3),
    # sums in
    mass_sum: wp.array(dtype=wp.int64),
    moment_sum: wp.array(dtype=vec3l),
    momentum_sum: wp.array(dtype=vec3l),
    angular_momentum_sum: wp.array(dtype=vec3l),
    inertia_sum: wp.array(dtype=vec6l),
    wall_energy_sum: wp.array(dtype=vec2l),
    # motion out (root slots only)
    mass: wp.array(dtype=float),
    center: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
    inv_inertia: wp.array(dtype=wp.mat33),
    wall_energy: wp.array(dtype=float),
):
    """Mass, centre, velocity, angular velocity, world inverse inertia and wall-contact energies of
    each fragment (one thread per fragment slot, those past ``fragment_count`` idle), from the sums of
    :func:`fragment_accumulate_kernel`: mass, first moment about the root, momentum, angular momentum
    and inertia about the root."""
    f = wp.tid()
    if f >= fragment_count[0]:
        return
    root = fragment_root[f]
    units = world_units[block_world[root]]
    M = from_fixed(mass_sum[f], units.mass)
    d = from_fixed3(moment_sum[f], units.moment) / M
    P = from_fixed3(momentum_sum[f], units.momentum)
    s = inertia_sum[f]
    c = units.inertia
    xy = from_fixed(s[3], c)
    xz = from_fixed(s[4], c)
    yz = from_fixed(s[5], c)
    inertia_root = wp.mat33(from_fixed(s[0], c), xy, xz, xy, from_fixed(s[1], c), yz, xz, yz, from_fixed(s[2], c))
    eye = wp.identity(n=3, dtype=float)
    inertia_center = inertia_root - M * (wp.dot(d, d) * eye - wp.outer(d, d))
    L_center = from_fixed3(angular_momentum_sum[f], units.angular_momentum) - wp.cross(d, P)
    inv = inverse_spd(inertia_center)
    mass[f] = M
    center[f] = (block_rest_position[root] + block_displacement[root]) + d
    velocity[f] = P / M
    angular_velocity[f] = inv * L_center
    inv_inertia[f] = inv
    for k in range(wall_count):
        e = wall_energy_sum[f * wall_count + k]
        wall_energy[f * wall_count + k] = float(from_fixed_energy(e[0], e[1], units))


@wp.kernel
def fragment_flag_kernel(label: wp.array(dtype=wp.int32), flag: wp.array(dtype=wp.int32)):
    """``flag[i] = 1`` where block ``i`` is its fragment's root (its own label), else 0."""
    i = wp.tid()
    flag[i] = wp.where(label[i] == i, 1, 0)


@wp.kernel
def fragment_number_kernel(
    label: wp.array(dtype=wp.int32),
    root_start: wp.array(dtype=wp.int32),
    block_fragment: wp.array(dtype=wp.int32),
    fragment_count: wp.array(dtype=wp.int32),
):
    """``block_fragment[i]``: the number of roots below block ``i``'s root (the exclusive scan of the
    root flags, read at the root), so that the fragments are numbered 0..F-1 in the order of their
    roots; ``fragment_count[0] = F``."""
    i = wp.tid()
    block_fragment[i] = root_start[label[i]]
    if i == 0:
        fragment_count[0] = root_start[label.shape[0]]


@wp.kernel
def fragment_root_kernel(label: wp.array(dtype=wp.int32), block_fragment: wp.array(dtype=wp.int32), fragment_root: wp.array(dtype=wp.int32)):
    """``fragment_root[f]``: the root block of fragment ``f`` (written by the root itself)."""
    i = wp.tid()
    if label[i] == i:
        fragment_root[block_fragment[i]] = i


class FragmentIndex:
    """The fragments of a labelling, numbered 0..F-1 in the order of their root blocks, so that the
    per-fragment arrays need F entries, not N (an intact bed has one fragment per grain).

    - ``block_label`` (N,) int32: the root (smallest block index) of each block's fragment: the
      array given, read at every :meth:`number` (the broad phase's labels, or the model's grain roots);
    - ``block_fragment`` (N,) int32: the fragment number of each block, 0..F-1;
    - ``fragment_root`` (capacity,) int32: the root block of fragment ``f < F``;
    - ``fragment_count`` (1,) int32: F on the device (the per-step kernels read it there, so that a
      captured step stays valid while the capacity holds);
    - ``count`` (host int): F at the last :meth:`number`; ``capacity`` (host int): the size of
      ``fragment_root`` and of the per-fragment arrays of :class:`FragmentMotion`; ``version``
      (host int): how many times ``capacity`` grew (a captured graph must then be captured again).
    """

    #: capacity growth factor when the fragments no longer fit
    GROWTH = 1.5

    def __init__(self, model, block_label):
        n = max(model.block_count, 1)
        dev = model.device
        self.block_label = block_label
        self.block_fragment = wp.zeros(n, dtype=wp.int32, device=dev)
        self.fragment_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.count = 0
        self.capacity = max(int(model.grain_count), 1)
        self.fragment_root = wp.zeros(self.capacity, dtype=wp.int32, device=dev)
        self.version = 0

    def number(self, model, scratch=None) -> int:
        """Number the fragments of ``block_label`` as it stands now; grow the capacity when they do not
        fit. One host read (the count). ``scratch``: two (N + 1,) int32 arrays whose contents may be
        overwritten, the first with a 0 at index N that stays 0 (else two are allocated for the call).
        Returns F."""
        n = model.block_count
        if n == 0:
            self.count = 0
            return 0
        if scratch is None:
            scratch = (wp.zeros(n + 1, dtype=wp.int32, device=model.device), wp.zeros(n + 1, dtype=wp.int32, device=model.device))
        flag_ext, root_start = scratch
        wp.launch(fragment_flag_kernel, dim=n, inputs=[self.block_label], outputs=[flag_ext[0:n]], device=model.device)
        wp.utils.array_scan(flag_ext, root_start, inclusive=False)
        wp.launch(fragment_number_kernel, dim=n, inputs=[self.block_label, root_start], outputs=[self.block_fragment, self.fragment_count], device=model.device)
        self.count = int(self.fragment_count.numpy()[0])
        if self.count > self.capacity:
            self.capacity = max(int(np.ceil(self.GROWTH * self.capacity)), int(np.ceil(1.25 * self.count)))
            self.fragment_root = wp.zeros(self.capacity, dtype=wp.int32, device=model.device)
            self.version += 1
        wp.launch(fragment_root_kernel, dim=n, inputs=[self.block_label, self.block_fragment], outputs=[self.fragment_root], device=model.device)
        return self.count


class FragmentMotion:
    """Preallocated per-fragment arrays (indexed by the fragment number of a :class:`FragmentIndex`,
    sized by its capacity) and their update; ``sums``: the solver's
    :class:`granwarp.kernels.loads.LoadSums` (its units and overflow flag)."""

    def __init__(self, model, sums):
        self.sums = sums
        self.capacity = 0
        #: fragment number of every block at the last update (``FragmentIndex.block_fragment``)
        self.block_fragment = None
        self.fit(model, max(int(model.grain_count), 1))
        # recorded launches for one (state, index, capacity): State never reallocates its arrays
        self._key = None
        self._launches = ()

    def fit(self, model, capacity: int):
        """Allocate the arrays for ``capacity`` fragments unless they have that size already (then a
        no-op: call it before capturing a step, so that nothing is allocated in the capture)."""
        capacity = max(int(capacity), 1)
        if capacity == self.capacity:
            return
        self.capacity = capacity
        n, dev = capacity, model.device
        walls = max(n * model.world_wall_count, 1)
        self.mass = wp.zeros(n, dtype=float, device=dev)
        self.center = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.velocity = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.angular_velocity = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.inv_inertia = wp.zeros(n, dtype=wp.mat33, device=dev)
        self.wall_energy = wp.zeros(walls, dtype=float, device=dev)
        #: fine and coarse counts of the energy units of the block's world (``sums.units``), summed by the block contact's filter pass
        self.contact_energy = wp.zeros(n, dtype=vec2l, device=dev)
        # the fixed-point sums of the accumulate pass
        self.mass_sum = wp.zeros(n, dtype=wp.int64, device=dev)
        self.moment_sum = wp.zeros(n, dtype=vec3l, device=dev)
        self.momentum_sum = wp.zeros(n, dtype=vec3l, device=dev)
        self.angular_momentum_sum = wp.zeros(n, dtype=vec3l, device=dev)
        self.inertia_sum = wp.zeros(n, dtype=vec6l, device=dev)
        self.wall_energy_sum = wp.zeros(walls, dtype=vec2l, device=dev)
        self._key = None

    def update(self, model, state, index):
        """Fill every array from ``state`` for the fragments of ``index`` (a :class:`FragmentIndex`,
        numbered)."""
        self.block_fragment = index.block_fragment
        if model.block_count == 0:
            return
        self.fit(model, index.capacity)
        # the sums accumulate in the outputs (see the module docstring)
        for a in (self.mass_sum, self.moment_sum, self.momentum_sum, self.angular_momentum_sum, self.inertia_sum, self.wall_energy_sum, self.contact_energy):
            run(a.zero_)
        # the recorded launches hold these arrays (kept alive by the reference)
        key = (state, index, index.version, self.capacity)
        if self._key is None or self._key[0] is not state or self._key[1] is not index or self._key[2:] != key[2:]:
            self._launches = self._record(model, state, index)
            self._key = key
        for cmd in self._launches:
            run(cmd.launch)

    def _record(self, model, state, index):
        accumulate = wp.launch(
            fragment_accumulate_kernel,
            dim=model.block_count,
            inputs=[
                model.block_rest_position,
                model.block_inv_mass,
                model.block_inv_inertia,
                model.block_world,
                model.world_wall_count,
                model.wall_slot_count,
                self.sums.units,
                index.block_label,
                index.block_fragment,
                state.block_displacement,
                state.block_orientation,
                state.block_velocity,
                state.block_angular_momentum,
                state.block_wall_slots,
                state.wall_normal_spring,
            ],
            outputs=[*self._sums(), self.sums.overflow],
            device=model.device,
            record_cmd=True,
        )
        finalize = wp.launch(
            fragment_finalize_kernel,
            dim=self.capacity,
            inputs=[model.block_rest_position, model.block_world, model.world_wall_count, self.sums.units, index.fragment_root, index.fragment_count, state.block_displacement, *self._sums()],
            outputs=[self.mass, self.center, self.velocity, self.angular_velocity, self.inv_inertia, self.wall_energy],
            device=model.device,
            record_cmd=True,
        )
        return accumulate, finalize

    def _sums(self):
        return self.mass_sum, self.moment_sum, self.momentum_sum, self.angular_momentum_sum, self.inertia_sum, self.wall_energy_sum
