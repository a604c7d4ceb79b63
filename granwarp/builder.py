"""ModelBuilder: grains, material and walls in numpy, validated once, finalized into a Model."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import geometry
from .errors import ConfigError, GranwarpError
from .kernels.wall_contact import MAX_WORLD_WALLS, WALL_SLOTS
from .material import CONTACT_LAWS, Material, restitution_damping_factor
from .mesh import matrix_to_quat
from .model import Model
from .packing import container_walls

#: walls of one world at most: a pair slot of ``State.block_wall_slots`` holds the wall's index + 1 in 8 bits
MAX_WALLS = MAX_WORLD_WALLS

#: second word of the Weibull strengths' seed (``[strength_seed, WEIBULL_STREAM]``): a stream of its
#: own, apart from the orientations and the packing drawn from the same ``simulation.seed``
WEIBULL_STREAM = 0x57E1B


def weibull_strength_factors(count: int, modulus: float, seed: int) -> np.ndarray:
    """(count,) float64 strength factors ``X = W / Gamma(1 + 1/m)`` with ``W`` standard Weibull of
    modulus ``m`` (``P(W > w) = exp(-w^m)``), so ``E[X] = 1``: the scale of ``X`` is
    ``1 / Gamma(1 + 1/m)``. Drawn in beam order from ``numpy.random.default_rng([seed, WEIBULL_STREAM])``:
    the same seed and mesh give the same strengths."""
    rng = np.random.default_rng([int(seed), WEIBULL_STREAM])
    return rng.weibull(float(modulus), int(count)) / math.gamma(1.0 + 1.0 / float(modulus))


def softening_limit(fracture_energy, young, tensile_strength, length):
    """kappa_f per beam: the failure ratio at which a softening beam's stress reaches zero,
    ``2 G_f E / (sigma_t^2 L)`` (float64, >= 1), and how many beams were clamped to 1 (brittle).

    ``fracture_energy`` G_f (J/m^2; None: brittle, all 1), ``young`` E of the beams (Pa),
    ``tensile_strength`` sigma_t per beam (Pa), ``length`` L per beam (m). Linear softening from
    ``sigma_t`` at the strain ``sigma_t / E`` to zero at ``kappa_f sigma_t / E`` takes
    ``0.5 sigma_t (kappa_f sigma_t / E) L = G_f`` per unit bond area; ``kappa_f < 1`` would need a
    snap-back (a beam longer than ``2 G_f E / sigma_t^2``) and breaks brittle instead."""
    length = np.asarray(length, dtype=np.float64)
    if fracture_energy is None:
        return np.ones_like(length), 0
    sigma = np.broadcast_to(np.asarray(tensile_strength, dtype=np.float64), length.shape)
    kappa = 2.0 * float(fracture_energy) * float(young) / (sigma**2 * length)
    clamped = int(np.count_nonzero(kappa < 1.0))
    return np.maximum(kappa, 1.0), clamped


@dataclass
class _Wall:
    point: np.ndarray
    normal: np.ndarray
    friction: float
    name: str
    stiffness: float | None = None


class ModelBuilder:
    """Collect grains, walls and measuring points; ``finalize(device)`` validates and builds a Model.

    Example::

        b = ModelBuilder(Material())
        b.add_grains(points, tets, tet_grain)          # numpy, m
        b.add_wall(point=(0, 0, 0), normal=(0, 0, 1), friction=0.5, name="floor")
        model = b.finalize("cpu")
    """

    def __init__(self, material: Material | None = None, gravity=(0.0, 0.0, -9.81)):
        self.material = material or Material()
        self.gravity = np.asarray(gravity, dtype=np.float64)
        self.mass_scaling = 1.0
        self.local_damping = 0.0
        #: grains whose beam spectrum stands for all (None: every grain); instances of one template share it
        self.spectrum_grains = None
        #: seed of the Weibull bond strengths (``material.weibull_modulus``; a scene sets it from
        #: ``simulation.seed``)
        self.strength_seed = 0
        self._points = []
        self._tets = []
        self._grain = []
        self._grain_velocity = []
        self._grain_angular_velocity = []
        self._grain_center = []
        self._point_offset = 0
        self._grain_offset = 0
        self._grain_diameter = []
        self.walls: list[_Wall] = []
        self.measuring_points = []
        #: the pressure plate's wall index (-1: none), the plate load (N) that stops the run and the
        #: wall the plate presses against (-1: the first wall facing the plate, if any), of the
        #: world being built
        self.plate_wall = -1
        self.plate_stop_force = None
        self.base_wall = -1
        #: worlds (:meth:`begin_world`): the index of the world being built, and per world its first
        #: grain, wall and measuring point, its plate and base walls and its Weibull seed
        self.world = 0
        #: the bond strengths (tensile, shear) in Pa of the world being built (None: the material's;
        #: an ensemble varying a material strength sets it per world, :meth:`begin_world`)
        self.world_strengths = None
        self._world_strength = []
        #: the bonds' fracture energy (J/m^2) of the world being built (None: the material's)
        self.world_fracture_energy = None
        self._world_fracture_energy = []
        self._world_start = [(0, 0, 0)]
        self._world_plate = []
        self._world_base = []
        self._world_seed = []

    @property
    def grain_count(self) -> int:
        """Grains added so far (the global id of the next grain)."""
        return self._grain_offset

    # ------------------------------------------------------------------ input
    def begin_world(self, strength_seed=None, strengths=None, fracture_energy=None):
        """Start the next world of an ensemble: the grains, walls, plate and measuring points added
        from now on belong to it (those added before to the previous one; a builder that never calls
        this builds one world). Worlds share the material and the time step but never touch: no
        contact across worlds, each its own walls and plate, its own stop rule. Every world must have
        the same walls in the same order. ``strength_seed``: the seed of this world's Weibull bond
        strengths (None: keep :attr:`strength_seed`); ``strengths``: ``(tensile, shear)`` Pa of this
        world's bonds (None: the material's); ``fracture_energy`` J/m^2 of this world's bonds (None: the
        material's). Returns the new world's index."""
        self._close_world()
        self.world += 1
        self.world_strengths = None if strengths is None else (float(strengths[0]), float(strengths[1]))
        self.world_fracture_energy = None if fracture_energy is None else float(fracture_energy)
        self._world_start.append((self._grain_offset, len(self.walls), len(self.measuring_points)))
        self.plate_wall, self.base_wall = -1, -1
        if strength_seed is not None:
            self.strength_seed = int(strength_seed)
        return self.world

    def _close_world(self):
        """Record the plate, base and seed of the world being built (once per world)."""
        if len(self._world_plate) == self.world + 1:
            return
        self._world_plate.append(self.plate_wall)
        self._world_base.append(self.base_wall)
        self._world_seed.append(int(self.strength_seed))
        self._world_strength.append(self.world_strengths)
        self._world_fracture_energy.append(self.world_fracture_energy)

    def add_grains(self, points, tets, tet_grain, velocity=None, angular_velocity=None, diameter=None):
        """Add blocks: ``points`` (P,3) m, ``tets`` (T,4) vertex ids, ``tet_grain`` (T,) local grain ids
        0..G-1. ``velocity`` / ``angular_velocity``: the grains' initial rigid motion, (G,3) per grain
        or one (3,) for all (m/s, and rad/s about the grain's volume centroid; None: at rest);
        ``model.state()`` of the finalized model starts with it (see
        :meth:`granwarp.Model.initial_velocities`). ``diameter`` (G,) or one value, m: the grains'
        nominal size (``model.host["grain_diameter"]``; None: twice the largest distance of a grain's
        vertex from its volume centroid). Returns the global ids of the new grains."""
        points = np.asarray(points, dtype=np.float64)
        tets = np.asarray(tets, dtype=np.int64)
        tet_grain = np.asarray(tet_grain, dtype=np.int64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise GranwarpError(f"points must have shape (P, 3) (got {points.shape})")
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise GranwarpError(f"tets must have shape (T, 4) (got {tets.shape})")
        if tet_grain.shape != (tets.shape[0],):
            raise GranwarpError(f"tet_grain must have shape ({tets.shape[0]},) (got {tet_grain.shape})")
        if tets.size and (tets.min() < 0 or tets.max() >= len(points)):
            raise GranwarpError("tets reference points that do not exist")
        g = int(tet_grain.max()) + 1 if tet_grain.size else 0
        velocity = np.zeros((g, 3)) if velocity is None else np.broadcast_to(np.asarray(velocity, float), (g, 3))
        angular_velocity = (
            np.zeros((g, 3)) if angular_velocity is None else np.broadcast_to(np.asarray(angular_velocity, float), (g, 3))
        )
        self._points.append(points)
        self._tets.append(tets + self._point_offset)
        self._grain.append(tet_grain + self._grain_offset)
        self._grain_velocity.append(np.array(velocity))
        self._grain_angular_velocity.append(np.array(angular_velocity))
        self._grain_diameter.append(np.full(g, np.nan) if diameter is None else np.broadcast_to(np.asarray(diameter, float), (g,)).copy())
        self._point_offset += len(points)
        ids = np.arange(self._grain_offset, self._grain_offset + g)
        self._grain_offset += g
        return ids

    def add_wall(self, point, normal, friction=0.5, name=None, stiffness=None):
        """Add an infinite plane through ``point`` (m) with ``normal`` pointing into the domain,
        Coulomb ``friction`` and penalty ``stiffness`` (Pa/m; None: the material's contact stiffness).
        Returns the wall index."""
        normal = np.asarray(normal, dtype=np.float64)
        length = np.linalg.norm(normal)
        label = name or f"walls[{len(self.walls)}]"
        if not np.isfinite(length) or length == 0.0:
            raise ConfigError(f"{label}.normal must be a non-zero vector (got {normal.tolist()})")
        if not friction >= 0.0:
            raise ConfigError(f"{label}.friction must be >= 0 (got {friction})")
        if stiffness is not None and not stiffness > 0.0:
            raise ConfigError(f"{label}.stiffness must be positive in Pa/m (got {stiffness})")
        self.walls.append(_Wall(np.asarray(point, dtype=np.float64), normal / length, float(friction), label, stiffness))
        return len(self.walls) - 1

    def add_box(self, lower, upper, friction=0.5, stiffness=None):
        """Add a container open at the top, of inner bounds ``lower``/``upper`` (m): the base and four
        side walls of :func:`granwarp.packing.box_walls` (named :data:`granwarp.packing.BOX_WALL_NAMES`).
        The base is the wall a plate presses against. Returns the five wall indices."""
        return self.add_container("box", lower, upper, friction, stiffness)

    def add_container(self, kind, lower, upper, friction=0.5, stiffness=None, facets=32):
        """Add the container ``kind`` (``"box"`` or ``"cylinder"``, :func:`granwarp.packing.container_walls`)
        in the bounds ``lower``/``upper`` (m): its base first, then its sides. The base is the wall a
        plate presses against. Returns the wall indices."""
        walls = container_walls(kind, lower, upper, facets)
        ids = [self.add_wall(p, n, friction, name=name, stiffness=stiffness) for name, p, n in walls]
        self.base_wall = ids[0] - self._world_start[-1][1]  # within its world
        return ids

    def add_plate(self, axis: int, position: float, friction=0.5, stiffness=None, stop_force=None):
        """Add the pressure plate: a wall named ``plate`` through ``position`` (m) along ``axis`` (0, 1,
        2) whose normal points to ``-axis`` (the plate presses towards lower coordinates; drive it with
        :meth:`granwarp.Control.set_wall_velocity`). ``stop_force`` (N, None: never): the plate load at
        which ``State.stop_step`` is set. Returns the wall index."""
        if self.plate_wall >= 0:
            raise ConfigError("the model has a plate already: add_plate() once")
        if stop_force is not None and not stop_force > 0.0:
            raise ConfigError(f"plate.stop_force must be positive in N (got {stop_force})")
        given = None if stop_force is None else float(stop_force)
        if self.world > 0 and any(p >= 0 for p in self._world_plate) and given != self.plate_stop_force:
            raise ConfigError(f"plate.stop_force: every world's plate needs the same stop force (got {given}, before {self.plate_stop_force})")
        point = np.zeros(3)
        point[axis] = position
        normal = np.zeros(3)
        normal[axis] = -1.0
        wall = self.add_wall(point, normal, friction, name="plate", stiffness=stiffness)
        self.plate_wall = wall - self._world_start[-1][1]  # within its world
        self.plate_stop_force = None if stop_force is None else float(stop_force)
        return wall

    def add_measuring_point(self, wall, center, radius, name):
        """Record the wall-normal contact force inside a circle of ``radius`` (m) around ``center``."""
        if not radius > 0.0:
            raise ConfigError(f"measuring_points '{name}'.radius must be positive (got {radius})")
        self.measuring_points.append((int(wall), np.asarray(center, dtype=np.float64), float(radius), name, self.world))
        return len(self.measuring_points) - 1

    # --------------------------------------------------------------- finalize
    def finalize(self, device="cpu") -> Model:
        """Validate everything and build the Model on ``device``."""
        mat = self.material
        mat.validate()
        self._close_world()
        if not self.mass_scaling >= 1.0:
            raise ConfigError(f"simulation.mass_scaling must be >= 1 (got {self.mass_scaling})")
        if not self._tets:
            raise GranwarpError("the model has no blocks: add grains before finalize()")
        points = np.concatenate(self._points)
        tets = geometry.orient_tets(points, np.concatenate(self._tets))
        grain = np.concatenate(self._grain)
        verts = points[tets]  # (N,4,3)
        volume = geometry.tet_volume(verts)
        if np.any(volume <= 0.0):
            bad = int(np.argmin(volume))
            raise GranwarpError(f"tet {bad} has non-positive volume {volume[bad]:.3e} m^3: the mesh is inverted or degenerate")
        centroid = geometry.tet_centroid(verts)
        mass = mat.density * volume
        inertia = geometry.tet_inertia(verts, mat.density)
        scale = float(self.mass_scaling)
        inv_inertia = np.linalg.inv(inertia * scale)
        rel = verts - centroid[:, None, :]
        radius = np.linalg.norm(rel, axis=2).max(axis=1)
        face_area = block_face_areas(rel)

        # beams: face-sharing tets of the same grain
        face_tets, face_vertices = geometry.interior_faces(tets)
        same = grain[face_tets[:, 0]] == grain[face_tets[:, 1]]
        face_tets, face_vertices = face_tets[same], face_vertices[same]
        area, length, frame = geometry.beam_geometry(points, centroid, face_tets, face_vertices)  # frame rows e1, e2, e3
        i, j = face_tets[:, 0], face_tets[:, 1]
        E, G, kappa = mat.beam_modulus, mat.beam_shear_modulus, mat.shear_coefficient
        I_sec = area**2 / (4.0 * np.pi)
        J_sec = 2.0 * I_sec
        phi = 12.0 * E * I_sec / (kappa * G * area * length**2)
        axial_k = E * area / length
        torsion_k = G * J_sec / length
        bend_k = E * I_sec / ((1.0 + phi) * length**3)
        m_red = (mass[i] * mass[j] / (mass[i] + mass[j])) * scale
        beta = 2.0 * mat.beam_damping * np.sqrt(m_red / axial_k)
        big = 1.0e30 if mat.unbreakable else None
        sigma_t = mat.tensile_strength if mat.beam_tensile_strength is None else mat.beam_tensile_strength
        tau_c = mat.shear_strength if mat.beam_shear_strength is None else mat.beam_shear_strength
        tensile = np.full(len(i), big or sigma_t)
        shear = np.full(len(i), big or tau_c)
        worlds = self._world_layout(grain, face_tets)
        if big is None:
            for w, strengths in enumerate(self._world_strength):
                if strengths is not None:
                    if mat.beam_tensile_strength is not None or mat.beam_shear_strength is not None:
                        raise ConfigError("a world's bond strengths replace the material's: leave material.beam_tensile_strength and beam_shear_strength unset")
                    b0, b1 = worlds["beam_start"][w], worlds["beam_start"][w + 1]
                    tensile[b0:b1], shear[b0:b1] = strengths
        factor = np.ones(len(i))
        if mat.weibull_modulus is not None and not mat.unbreakable:
            # each world draws its beams' factors from its own seed, in beam order (as a run of its own would)
            starts = worlds["beam_start"]
            for w, seed in enumerate(self._world_seed):
                factor[starts[w] : starts[w + 1]] = weibull_strength_factors(int(starts[w + 1] - starts[w]), mat.weibull_modulus, seed)
            tensile, shear = tensile * factor, shear * factor
        # per world (each its own fracture energy under ensemble.vary; the same elementwise values otherwise)
        kappa_f, clamped = np.ones(len(i)), 0
        for w, own in enumerate(self._world_fracture_energy):
            g_f = mat.fracture_energy if own is None else own
            b0, b1 = worlds["beam_start"][w], worlds["beam_start"][w + 1]
            kappa_f[b0:b1], c = softening_limit(None if mat.unbreakable or not g_f else g_f, E, tensile[b0:b1], length[b0:b1])
            clamped += c
        if clamped:
            worst = float(np.max(tensile**2 * length / (2.0 * E)))
            warnings.warn(
                f"material.fracture_energy: {clamped} of {len(i)} beams would snap back (2 G_f E / (sigma_t^2 L) < 1) "
                f"and break brittle; raise it to {worst:.3g} J/m^2 or more to soften them all",
                stacklevel=2,
            )

        # each world's contact stiffness from its own blocks (the stiffness of the single run it is)
        world_kn = []
        for w in range(worlds["count"]):
            b0, b1 = worlds["beam_start"][w], worlds["beam_start"][w + 1]
            k0, k1 = worlds["block_start"][w], worlds["block_start"][w + 1]
            h_block = float(np.mean(length[b0:b1])) if b1 > b0 else float(np.cbrt(np.mean(volume[k0:k1])))
            world_kn.append(mat.contact_stiffness if mat.contact_stiffness is not None else default_contact_stiffness(mat, h_block))
        kn = world_kn[0]
        ks_ratio = mat.shear_stiffness_ratio if mat.shear_stiffness_ratio is not None else 1.0 / (2.0 * (1.0 + mat.poisson))

        if worlds["wall_count"] > MAX_WALLS:
            raise ConfigError(f"{worlds['wall_count']} walls (container, plate and [[walls]] together): at most {MAX_WALLS}; merge or drop some")
        model = Model()
        model.device = wp.get_device(device)
        model.block_count = len(tets)
        model.beam_count = len(i)
        model.wall_count = len(self.walls)
        model.measure_count = len(self.measuring_points)
        model.grain_count = int(self._grain_offset)
        model.material = mat
        model.mass_scaling = scale
        model.contact_normal_stiffness = float(kn)
        model.contact_shear_stiffness = float(kn * ks_ratio)
        model.contact_damping_ratio = restitution_damping_factor(mat.restitution)
        model.contact_friction = float(mat.friction)
        model.contact_law = CONTACT_LAWS.index(mat.contact_law)

        def arr(a, dtype):
            return wp.array(np.ascontiguousarray(a), dtype=dtype, device=model.device)

        model.world_contact_normal_stiffness = arr(np.array(world_kn, np.float32), float)
        model.world_contact_shear_stiffness = arr((np.array(world_kn, np.float64) * ks_ratio).astype(np.float32), float)

        model.block_rest_position = arr(centroid.astype(np.float32), wp.vec3)
        model.block_rest_vertices = arr(rel.reshape(-1, 3).astype(np.float32), wp.vec3)
        model.block_volume = arr(volume.astype(np.float32), float)
        model.block_mass = arr(mass.astype(np.float32), float)
        model.block_inv_mass = arr((1.0 / (mass * scale)).astype(np.float32), float)
        model.block_inv_inertia = arr(inv_inertia.astype(np.float32), wp.mat33)
        model.block_radius = arr(radius.astype(np.float32), float)
        model.block_face_area = arr(face_area.mean(axis=1).astype(np.float32), float)
        model.block_grain = arr(grain.astype(np.int32), wp.int32)
        # smallest block index of each block's grain: the fragment label while every beam holds
        root = np.full(int(grain.max()) + 1, len(grain), dtype=np.int64)
        np.minimum.at(root, grain, np.arange(len(grain)))
        model.block_grain_root = arr(root[grain].astype(np.int32), wp.int32)
        model.beam_blocks = arr(face_tets.astype(np.int32), wp.vec2i)
        # the rest frame as the rotation whose columns are e1, e2, e3 (16 B, not a 36 B matrix); the
        # rest chord is beam_rest_length * e1 (the kernel rebuilds both)
        model.beam_rest_rotation = arr(matrix_to_quat(np.swapaxes(frame, 1, 2)).astype(np.float32), wp.quat)
        model.beam_rest_length = arr(length.astype(np.float32), float)
        model.beam_area = arr(area.astype(np.float32), float)
        model.beam_axial_stiffness = arr(axial_k.astype(np.float32), float)
        model.beam_torsion_stiffness = arr(torsion_k.astype(np.float32), float)
        model.beam_bending_stiffness = arr(bend_k.astype(np.float32), float)
        model.beam_shear_factor = arr(phi.astype(np.float32), float)
        model.beam_damping = arr(beta.astype(np.float32), float)
        model.beam_tensile_strength = arr(tensile.astype(np.float32), float)
        model.beam_shear_strength = arr(shear.astype(np.float32), float)
        model.beam_softening_limit = arr(kappa_f.astype(np.float32), float)
        walls = self.walls
        model.wall_normal = arr(np.array([w.normal for w in walls], np.float32).reshape(-1, 3), wp.vec3)
        model.wall_friction = arr(np.array([w.friction for w in walls], np.float32), float)
        wall_world = np.repeat(np.arange(worlds["count"]), worlds["wall_count"])
        model.wall_stiffness = arr(np.array([w.stiffness or world_kn[k] for w, k in zip(walls, wall_world)], np.float32), float)
        model.wall_names = [w.name for w in walls]
        mps = self.measuring_points
        model.measure_wall = arr(np.array([m[0] for m in mps], np.int32), wp.int32)
        model.measure_center = arr(np.array([m[1] for m in mps], np.float32).reshape(-1, 3), wp.vec3)
        model.measure_radius = arr(np.array([m[2] for m in mps], np.float32), float)
        model.measure_names = [m[3] for m in mps]
        model.measure_world = arr(np.array([m[4] for m in mps], np.int32), wp.int32)
        for wall, _, _, name, world in mps:
            if wall // max(worlds["wall_count"], 1) != world:
                raise ConfigError(f"measuring_points '{name}': its wall {wall} is not a wall of its world {world}")
        per_world = worlds["wall_count"]
        plates, bases = [], []
        for w in range(worlds["count"]):
            first = w * per_world
            plate, base = self._world_plate[w], self._world_base[w]
            if plate >= 0 and base < 0:  # the first wall of the world facing the plate
                axis = int(np.argmax(np.abs(walls[first + plate].normal)))
                facing = [k for k in range(per_world) if k != plate and walls[first + k].normal[axis] > 0.999]
                base = facing[0] if facing else -1
            plates.append(first + plate if plate >= 0 else -1)
            bases.append(first + base if base >= 0 else -1)
        if len({(p - w * per_world if p >= 0 else -1) for w, p in enumerate(plates)}) > 1:
            raise ConfigError("every world needs the same walls: one has a plate where another has none, or elsewhere")
        model.world_count = worlds["count"]
        model.world_wall_count = per_world
        model.wall_slot_count = min(per_world, WALL_SLOTS)
        model.plate_wall = plates[0]
        model.base_wall = bases[0]
        model.block_world = arr(worlds["block_world"], wp.int32)
        model.wall_world = arr(np.repeat(np.arange(worlds["count"], dtype=np.int32), per_world), wp.int32)
        model.world_plate_wall = arr(np.array(plates, np.int32), wp.int32)
        model.world_base_wall = arr(np.array(bases, np.int32), wp.int32)
        if self.plate_stop_force is not None:
            model.plate_stop_force = self.plate_stop_force

        grain_velocity = np.concatenate(self._grain_velocity)
        grain_angular_velocity = np.concatenate(self._grain_angular_velocity)
        grain_volume = np.bincount(grain, weights=volume, minlength=model.grain_count)
        grain_center = np.stack(
            [np.bincount(grain, weights=volume * centroid[:, k], minlength=model.grain_count) for k in range(3)], axis=1
        ) / grain_volume[:, None]
        grain_diameter = np.concatenate(self._grain_diameter)
        unset = np.isnan(grain_diameter)
        if unset.any():
            reach = np.linalg.norm(verts - grain_center[grain][:, None, :], axis=2).max(axis=1)
            largest = np.zeros(model.grain_count)
            np.maximum.at(largest, grain, reach)
            grain_diameter[unset] = 2.0 * largest[unset]
        model.host = {
            "points": points,
            "tets": tets,
            "block_rest_position": centroid,
            "block_rest_vertices": rel,
            "block_volume": volume,
            "block_mass": mass,
            "block_inertia": inertia,
            "block_face_area": face_area.mean(axis=1),
            "block_grain": grain,
            "beam_blocks": face_tets,
            "beam_area": area,
            "beam_rest_length": length,
            "beam_rest_frame": frame,
            "beam_rest_midpoint": 0.5 * (centroid[i] + centroid[j]),
            "beam_strength_factor": factor,
            "beam_softening_limit": kappa_f,
            "grain_center": grain_center,
            "grain_velocity": grain_velocity,
            "grain_angular_velocity": grain_angular_velocity,
            "grain_diameter": grain_diameter,
            "wall_point": np.array([w.point for w in walls]).reshape(-1, 3),
            "wall_normal": np.array([w.normal for w in walls]).reshape(-1, 3),
            "gravity": self.gravity,
            "local_damping": self.local_damping,
            "block_world": worlds["block_world"],
            "world_block_start": worlds["block_start"],
            "world_beam_start": worlds["beam_start"],
            "world_grain_start": worlds["grain_start"],
            "world_measure_start": worlds["measure_start"],
            "world_contact_normal_stiffness": np.array(world_kn, np.float64),
            "world_plate_wall": np.array(plates, np.int64),
            "world_base_wall": np.array(bases, np.int64),
        }
        model.dt_critical = critical_time_step(model, self.spectrum_grains)
        return model


    def _world_layout(self, grain, beam_blocks) -> dict:
        """The worlds' index ranges (int64 prefix arrays of length ``count + 1``) over the blocks, beams,
        grains and measuring points, each block's world (int32), and the walls per world; refuses
        worlds whose walls differ in number."""
        count = self.world + 1
        grain_start = np.array([g for g, _, _ in self._world_start] + [self._grain_offset], np.int64)
        wall_start = np.array([k for _, k, _ in self._world_start] + [len(self.walls)], np.int64)
        measure_start = np.array([m for _, _, m in self._world_start] + [len(self.measuring_points)], np.int64)
        walls = np.diff(wall_start)
        if np.any(walls != walls[0]):
            raise ConfigError(f"every world needs the same walls: the worlds have {sorted(set(walls.tolist()))} walls")
        if np.any(np.diff(grain_start) <= 0):
            raise GranwarpError("every world needs grains: add_grains() after each begin_world()")
        block_world = (np.searchsorted(grain_start, grain, side="right") - 1).astype(np.int32)
        block_start = np.searchsorted(block_world, np.arange(count + 1)).astype(np.int64)
        beam_world = block_world[np.asarray(beam_blocks, np.int64)[:, 0]] if len(beam_blocks) else np.zeros(0, np.int32)
        if np.any(np.diff(block_world) < 0) or np.any(np.diff(beam_world) < 0):
            raise GranwarpError("the worlds' blocks and beams must come in world order")
        beam_start = np.searchsorted(beam_world, np.arange(count + 1)).astype(np.int64)
        return {"count": count, "wall_count": int(walls[0]), "block_world": block_world, "block_start": block_start,
                "beam_start": beam_start, "grain_start": grain_start, "measure_start": measure_start}


def default_contact_stiffness(mat: Material, mean_beam_length: float) -> float:
    """``kn`` (Pa/m) when ``material.contact_stiffness`` is unset. Under the overlap-volume law it is
    tied to the lattice: ``beam_young / h`` (``h`` the mean beam length, m), so that a face pressed
    flat on a neighbour (or a wall) is as stiff in compression as the beam across a shared face of
    that area (``E A / L``): a closed crack carries load like the bond it replaced. Under the common
    plane it stays ``0.1 young / h``, the value its calibration was made with."""
    if mat.contact_law == "overlap_volume":
        return mat.beam_modulus / mean_beam_length
    return 0.1 * mat.young / mean_beam_length


def block_face_areas(verts):
    """(N, 4) areas (m^2) of the faces of the tets ``verts`` (N, 4, 3) (m), face ``k`` opposite vertex ``k``."""
    faces = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]
    return np.stack([geometry.triangle_area(verts[:, a], verts[:, b], verts[:, c]) for a, b, c in faces], axis=1)


def initial_block_velocities(model):
    """Per-block velocity (N,3) m/s and angular velocity (N,3) rad/s (numpy) from the grains' rigid
    motions: :meth:`granwarp.Model.initial_velocities` (``model.state()`` starts with them)."""
    return model.initial_velocities()


def beam_local_stiffness(length, area, E, G, kappa):
    """(B,12,12) Timoshenko space-frame stiffness in each beam's frame (float64, numpy).

    DOF order: ``u_i (x, y, z), theta_i, u_j, theta_j`` with x along the beam axis.
    """
    L = np.asarray(length, dtype=np.float64)
    A = np.asarray(area, dtype=np.float64)
    I = A**2 / (4.0 * np.pi)
    J = 2.0 * I
    phi = 12.0 * E * I / (kappa * G * A * L**2)
    kb = E * I / ((1.0 + phi) * L**3)
    K = np.zeros((len(L), 12, 12))
    ka, kt = E * A / L, G * J / L
    for (p, q), k in (((0, 6), ka), ((3, 9), kt)):
        K[:, p, p] = K[:, q, q] = k
        K[:, p, q] = K[:, q, p] = -k
    a, b, c = 6.0 * L, (4.0 + phi) * L**2, (2.0 - phi) * L**2
    t = 12.0 * np.ones_like(L)
    y_bend = [[t, a, -t, a], [a, b, -a, c], [-t, -a, t, -a], [a, c, -a, b]]
    z_bend = [[t, -a, -t, -a], [-a, b, a, c], [-t, a, t, a], [-a, c, a, b]]
    for dofs, block in (((1, 5, 7, 11), y_bend), ((2, 4, 8, 10), z_bend)):
        for r, dr in enumerate(dofs):
            for s, ds in enumerate(dofs):
                K[:, dr, ds] = kb * block[r][s]
    return K


def beam_network_lambda_max(model, grains=None, iterations=300, seed=0) -> float:
    """Largest eigenvalue (1/s^2) of ``M^-1 K`` of the beam network (power iteration, float64).

    ``K`` is assembled implicitly from :func:`beam_local_stiffness` (the same element the beam
    kernel applies), ``M`` holds each block's mass and full inertia tensor (with mass scaling).
    ``grains``: restrict to the beams of these grain ids (instances of one template share their
    spectrum, so one grain stands for all of them). The Rayleigh quotient converges from below; the
    returned value is raised by 2% to cover the residual of the iteration.
    """
    h = model.host
    mat = model.material
    beams = h["beam_blocks"]
    if grains is not None:
        keep = np.isin(h["block_grain"][beams[:, 0]], np.asarray(grains))
    else:
        keep = np.ones(len(beams), bool)
    if not keep.any():
        return 0.0
    bb = beams[keep]
    blocks, local = np.unique(bb.ravel(), return_inverse=True)
    local = local.reshape(-1, 2)
    n = len(blocks)
    K = beam_local_stiffness(h["beam_rest_length"][keep], h["beam_area"][keep], mat.beam_modulus, mat.beam_shear_modulus, mat.shear_coefficient)
    F = np.asarray(h["beam_rest_frame"], dtype=np.float64)[keep]
    scale = model.mass_scaling
    mass = h["block_mass"][blocks] * scale
    w, V = np.linalg.eigh(h["block_inertia"][blocks] * scale)
    inv_sqrt_inertia = np.einsum("nij,nj,nkj->nik", V, w**-0.5, V)
    idx = np.concatenate([6 * local[:, [0]] + np.arange(6), 6 * local[:, [1]] + np.arange(6)], axis=1)

    def apply(x):
        # x: (n,6) mass-normalized generalized displacement -> M^-1/2 K M^-1/2 x
        u = np.concatenate([x[:, :3] / np.sqrt(mass)[:, None], np.einsum("nij,nj->ni", inv_sqrt_inertia, x[:, 3:])], axis=1)
        ue = u.reshape(-1)[idx].reshape(-1, 4, 3)
        ul = np.einsum("bij,bkj->bki", F, ue).reshape(-1, 12)
        fl = np.einsum("bij,bj->bi", K, ul).reshape(-1, 4, 3)
        fw = np.einsum("bji,bkj->bki", F, fl).reshape(-1)
        out = np.zeros(6 * n)
        np.add.at(out, idx.reshape(-1), fw)
        out = out.reshape(n, 6)
        return np.concatenate([out[:, :3] / np.sqrt(mass)[:, None], np.einsum("nij,nj->ni", inv_sqrt_inertia, out[:, 3:])], axis=1)

    x = np.random.default_rng(seed).standard_normal((n, 6))
    lam = 0.0
    for _ in range(iterations):
        y = apply(x)
        lam = float(np.sum(x * y) / np.sum(x * x))
        x = y / np.linalg.norm(y)
    return 1.02 * lam


def critical_time_step(model, grains=None) -> float:
    """Largest stable step (s) of the explicit scheme, ``2 / omega_max`` reduced for beam damping.

    ``omega_max^2 <= lambda_beams + lambda_contact`` (the eigenvalue of a sum of stiffnesses is at most
    the sum): ``lambda_beams`` from :func:`beam_network_lambda_max`; ``lambda_contact`` is what one
    full-face contact of stiffness ``kn A_face`` adds between the block and an equal partner at the
    worst lever arm, ``2 kn A_face (1/m + r^2/I_min)`` (max over blocks; walls with their own
    stiffness count with theirs). Without the lever-arm term block-block contacts at ``kn = E/h``
    were seen to go unstable at the step this returned.

    Under the overlap-volume law (``material.contact_law = "overlap_volume"``) the normal force is
    ``kn (V / A_ref) dV/dx``: a face of area ``a`` pressed flat on a wall or a neighbour is the spring
    ``kn a^2 / A_ref`` (``A_ref`` the block's mean face area, so ``kn A_ref`` for a regular tet), and
    ``A_face`` above becomes ``A_face^2 / A_ref`` (at least ``A_face``: that law's step is at most
    the common plane's for the same ``kn``).
    """
    h = model.host
    mass = h["block_mass"] * model.mass_scaling
    inertia = h["block_inertia"] * model.mass_scaling
    lam_beam = beam_network_lambda_max(model, grains) if model.beam_count else 0.0
    verts = h["block_rest_vertices"]
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
    face_max = np.max([geometry.triangle_area(verts[:, a], verts[:, b], verts[:, c]) for a, b, c in faces], axis=0)
    r = np.linalg.norm(verts, axis=2).max(axis=1)
    i_min = np.linalg.eigvalsh(inertia)[:, 0]
    kn = float(np.max(model.host["world_contact_normal_stiffness"]))
    if model.wall_count:
        kn = max(kn, float(np.max(model.wall_stiffness.numpy())))
    if model.contact_law == CONTACT_LAWS.index("overlap_volume"):
        face_max = face_max**2 / h["block_face_area"]
    lam_contact = float(np.max(2.0 * kn * face_max * (1.0 / mass + r**2 / i_min)))
    omega = np.sqrt(lam_beam + lam_contact)
    beta = float(np.max(model.beam_damping.numpy())) if model.beam_count else 0.0
    zeta = 0.5 * beta * omega
    return float(2.0 / omega * (np.sqrt(1.0 + zeta**2) - zeta))
