"""Rigid-body motion of every fragment, for the contact dashpot (recomputed at the start of each step).

A fragment is a set of blocks connected by intact beams; its label is its smallest block index
(:func:`granwarp.kernels.broad_phase.launch_fragment_labels`, relabelled at every rebuild of the
candidate list; without block contact the grains, ``Model.block_grain_root``). Per fragment ``f``
(arrays indexed by the label, so of size N; only the roots are filled):

- ``mass`` (kg, inertial: with mass scaling), ``center`` (m, world centre of mass),
  ``velocity`` (m/s, of the centre), ``angular_velocity`` (rad/s, from the total angular momentum
  about the centre and the fragment's inertia tensor), ``inv_inertia`` (1/(kg m^2), world frame,
  about the centre);
- ``wall_energy`` (J, F x W): the elastic energy stored in the normal springs of the fragment's
  contacts with wall ``k`` (slot ``f W + k``): the sum of ``State.wall_normal_spring[.][0]`` over its blocks;
- ``contact_energy`` (J, F): the same over its contacts with other fragments (summed by the block
  contact stage's filter pass, :mod:`granwarp.kernels.block_contact`).

The contact dashpot acts on the fragments' rigid-body velocity at the contact point, not on the
touching block's own velocity (see :mod:`granwarp.kernels.contact_force`): sized on the fragment's
mass, a dashpot on one block has ``c dt / m_block = 2 zeta omega dt sqrt(M / m)``, which grows with
the number of blocks of the grain and passes the explicit limit 2 for fine meshes near the stable
step, while the fragment's velocity moves by only ``c dt / M`` per step.

Moments are taken about the fragment's root block (offsets of a few block sizes, exact in float32)
and shifted to the centre of mass; two launches, one atomic pass over the blocks (19 scalar adds
each) and one pass over the roots. The sums accumulate in the output arrays themselves (mass in
``mass``, first moment in ``center``, momentum in ``velocity``, angular momentum in
``angular_velocity``, inertia about the root in ``inv_inertia``), and the roots' pass turns each
root's sums into its outputs in place: the update clears the five arrays first (memsets), and no
second set of accumulators is held (76 B per block less). No allocation, no host read: capturable. The launches are recorded once per set of arrays (``wp.launch`` packs its
arguments in Python: 160 us of a 450 us CPU step for a 129-block grain, 55 us recorded).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def inverse_spd(a: wp.mat33):
    """Inverse of a symmetric positive-definite 3x3 matrix (an inertia tensor or its inverse), taken
    after scaling by the trace: the float32 determinant of a small block's inverse inertia (about
    h^-15) overflows below 2-3 mm tets and that of its inertia underflows, unscaled."""
    s = 1.0 / wp.trace(a)
    return wp.inverse(a * s) * s


@wp.kernel
def fragment_accumulate_kernel(
    # model
    block_rest_position: wp.array(dtype=wp.vec3),
    block_inv_mass: wp.array(dtype=float),
    block_inv_inertia: wp.array(dtype=wp.mat33),
    block_fragment: wp.array(dtype=wp.int32),
    wall_count: int,
    # state in
    block_displacement: wp.array(dtype=wp.vec3),
    block_orientation: wp.array(dtype=wp.quat),
    block_velocity: wp.array(dtype=wp.vec3),
    block_angular_momentum: wp.array(dtype=wp.vec3),
    block_wall_mask: wp.array(dtype=wp.int32),
    wall_normal_spring: wp.array(dtype=wp.vec2),
    # outputs (all zero on entry): the sums, in the arrays that the roots' pass turns into the motion
    mass_sum: wp.array(dtype=float),
    moment: wp.array(dtype=wp.vec3),
    momentum: wp.array(dtype=wp.vec3),
    angular_momentum: wp.array(dtype=wp.vec3),
    inertia: wp.array(dtype=wp.mat33),
    frag_wall_energy: wp.array(dtype=float),
):
    """Sum each block's mass, first moment, momentum, angular momentum and inertia about its
    fragment's root block into the root's slot, and the elastic energy of its wall contacts."""
    i = wp.tid()
    f = block_fragment[i]
    # offset from the root, from the small displacements first (float32 digits)
    r = (block_rest_position[i] - block_rest_position[f]) + (block_displacement[i] - block_displacement[f])
    m = 1.0 / block_inv_mass[i]
    v = block_velocity[i]
    q = block_orientation[i]
    R = wp.quat_to_matrix(q)
    inertia_world = R * inverse_spd(block_inv_inertia[i]) * wp.transpose(R)  # the model keeps only the inverse
    wp.atomic_add(mass_sum, f, m)
    wp.atomic_add(moment, f, m * r)
    wp.atomic_add(momentum, f, m * v)
    wp.atomic_add(angular_momentum, f, m * wp.cross(r, v) + block_angular_momentum[i])
    eye = wp.identity(n=3, dtype=float)
    wp.atomic_add(inertia, f, inertia_world + m * (wp.dot(r, r) * eye - wp.outer(r, r)))

    mask = block_wall_mask[i]
    if mask != 0:
        for k in range(wall_count):
            if (mask >> k) & 1 != 0:
                energy = wall_normal_spring[i * wall_count + k][0]
                if energy > 0.0:
                    wp.atomic_add(frag_wall_energy, f * wall_count + k, energy)


@wp.kernel
def fragment_finalize_kernel(
    block_rest_position: wp.array(dtype=wp.vec3),
    block_fragment: wp.array(dtype=wp.int32),
    block_displacement: wp.array(dtype=wp.vec3),
    # sums in, motion out (in place, root slots only)
    mass: wp.array(dtype=float),
    center: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
    inv_inertia: wp.array(dtype=wp.mat33),
):
    """Centre, velocity, angular velocity and world inverse inertia of each fragment (root threads),
    from the sums that :func:`fragment_accumulate_kernel` left in the same slots: mass, first moment
    about the root (in ``center``), momentum (in ``velocity``), angular momentum about the root (in
    ``angular_velocity``) and inertia about the root (in ``inv_inertia``)."""
    f = wp.tid()
    if block_fragment[f] != f:
        return
    M = mass[f]
    d = center[f] / M
    P = velocity[f]
    eye = wp.identity(n=3, dtype=float)
    inertia_center = inv_inertia[f] - M * (wp.dot(d, d) * eye - wp.outer(d, d))
    L_center = angular_velocity[f] - wp.cross(d, P)
    inv = inverse_spd(inertia_center)
    center[f] = (block_rest_position[f] + block_displacement[f]) + d
    velocity[f] = P / M
    angular_velocity[f] = inv * L_center
    inv_inertia[f] = inv


class FragmentMotion:
    """Preallocated per-fragment arrays (size N, indexed by the fragment label) and their update."""

    def __init__(self, model):
        n = max(model.block_count, 1)
        dev = model.device
        self.mass = wp.zeros(n, dtype=float, device=dev)
        self.center = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.velocity = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.angular_velocity = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.inv_inertia = wp.zeros(n, dtype=wp.mat33, device=dev)
        self.wall_energy = wp.zeros(max(n * model.world_wall_count, 1), dtype=float, device=dev)
        self.contact_energy = wp.zeros(n, dtype=float, device=dev)
        #: labels of the last update (the broad phase's array, or the model's grain roots)
        self.label = model.block_grain_root
        # recorded launches for one (state, label) pair: State never reallocates its arrays
        self._key = None
        self._launches = ()

    def update(self, model, state, label):
        """Fill every array from ``state`` with the fragment labels ``label`` (N,) int32."""
        self.label = label
        if model.block_count == 0:
            return
        # the sums accumulate in the outputs (see the module docstring)
        for a in (self.mass, self.center, self.velocity, self.angular_velocity, self.inv_inertia, self.wall_energy, self.contact_energy):
            a.zero_()
        # the recorded launches hold this state's and labels' arrays (kept alive by the reference)
        if self._key is None or self._key[0] is not state or self._key[1] is not label:
            self._launches = self._record(model, state, label)
            self._key = (state, label)
        for cmd in self._launches:
            cmd.launch()

    def _record(self, model, state, label):
        accumulate = wp.launch(
            fragment_accumulate_kernel,
            dim=model.block_count,
            inputs=[
                model.block_rest_position,
                model.block_inv_mass,
                model.block_inv_inertia,
                label,
                model.world_wall_count,
                state.block_displacement,
                state.block_orientation,
                state.block_velocity,
                state.block_angular_momentum,
                state.block_wall_mask,
                state.wall_normal_spring,
            ],
            outputs=[self.mass, self.center, self.velocity, self.angular_velocity, self.inv_inertia, self.wall_energy],
            device=model.device,
            record_cmd=True,
        )
        finalize = wp.launch(
            fragment_finalize_kernel,
            dim=model.block_count,
            inputs=[
                model.block_rest_position,
                label,
                state.block_displacement,
            ],
            outputs=[self.mass, self.center, self.velocity, self.angular_velocity, self.inv_inertia],
            device=model.device,
            record_cmd=True,
        )
        return accumulate, finalize
