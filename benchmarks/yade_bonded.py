"""YADE reference for benchmarks/bench.py: element-steps per second of a bonded bed.

A simple cubic lattice of N touching concrete-like spheres (radius R m), every touching pair glued
by a CohFrictMat cohesive bond (normal, shear and moment stiffness, breakable), resting on a fixed
base wall and compressed by a top wall moving down at V m/s; Newton integrator with gravity and
local damping 0.3, dt = 0.5 of the P-wave time step. After W warm-up iterations, K iterations are
timed; the last line printed is ``element-steps/s``. Run it with YADE (not with python):

    yade -n -x -j1 benchmarks/yade_bonded.py N K [W] [R] [V]
    yade -n -x -j1 benchmarks/yade_bonded.py 14560 200 200   # as many spheres as bench.py --grains 10 has tets

``-j T`` sets YADE's OpenMP threads. The lattice is ``ceil(N^(1/3))`` spheres on a side, filled
layer by layer, so exactly N spheres are made.
"""

import math
import sys
import time

import yade.config as yade_config
from yade import O, utils
from yade.wrapper import (
    Bo1_Sphere_Aabb,
    Bo1_Wall_Aabb,
    CohFrictMat,
    ForceResetter,
    FrictMat,
    Ig2_Sphere_Sphere_ScGeom6D,
    Ig2_Wall_Sphere_ScGeom,
    InsertionSortCollider,
    InteractionLoop,
    Ip2_CohFrictMat_CohFrictMat_CohFrictPhys,
    Ip2_FrictMat_FrictMat_FrictPhys,
    Law2_ScGeom6D_CohFrictPhys_CohesionMoment,
    Law2_ScGeom_FrictPhys_CundallStrack,
    NewtonIntegrator,
)

args = [a for a in sys.argv[1:] if not a.endswith(".py")]
if len(args) < 2:
    print("usage: yade -n -x benchmarks/yade_bonded.py N K [W] [R] [V]", file=sys.stderr)
    sys.exit(2)
N = int(args[0])  # spheres
K = int(args[1])  # timed iterations
W = int(args[2]) if len(args) > 2 else 200  # warm-up iterations
R = float(args[3]) if len(args) > 3 else 0.002  # m: sphere radius
V = float(args[4]) if len(args) > 4 else 0.5  # m/s: top wall speed
if N < 1 or K < 1 or W < 0 or R <= 0 or V <= 0:
    print("yade_bonded: N and K must be >= 1, W >= 0, R and V > 0", file=sys.stderr)
    sys.exit(2)

O.reset()
# concrete-like: E 30 GPa, 2400 kg/m3, 3 MPa tensile / 9 MPa shear bond strength
mat = O.materials.append(
    CohFrictMat(
        young=30e9, poisson=0.2, density=2400.0, frictionAngle=math.atan(0.5),
        normalCohesion=3e6, shearCohesion=9e6, isCohesive=True, momentRotationLaw=True,
        etaRoll=0.1, etaTwist=0.1, label="concrete",
    )
)
# the walls are plain frictional (ScGeom contacts, no bonds)
steel = O.materials.append(FrictMat(young=200e9, poisson=0.3, density=7800.0, frictionAngle=math.atan(0.3), label="steel"))
side = math.ceil(N ** (1.0 / 3.0))
spheres = []
for k in range(N):  # host-side scene setup, not timed
    i, j, layer = k % side, (k // side) % side, k // (side * side)
    spheres.append(utils.sphere((R + 2 * R * i, R + 2 * R * j, R + 2 * R * layer), R, material=mat))
O.bodies.append(spheres)
top = R + 2 * R * ((N - 1) // (side * side)) + R
base = O.bodies.append(utils.wall(0.0, axis=2, sense=1, material=steel))
plate = O.bodies.append(utils.wall(top, axis=2, sense=-1, material=steel))
O.bodies[plate].state.vel = (0.0, 0.0, -V)

aabb = Bo1_Sphere_Aabb(aabbEnlargeFactor=1.2)
ig2 = Ig2_Sphere_Sphere_ScGeom6D(interactionDetectionFactor=1.2)
O.engines = [
    ForceResetter(),
    InsertionSortCollider([aabb, Bo1_Wall_Aabb()], verletDist=0.1 * R),
    InteractionLoop(
        [ig2, Ig2_Wall_Sphere_ScGeom()],
        [Ip2_CohFrictMat_CohFrictMat_CohFrictPhys(setCohesionNow=True, setCohesionOnNewContacts=False),
         Ip2_FrictMat_FrictMat_FrictPhys()],
        [Law2_ScGeom6D_CohFrictPhys_CohesionMoment(useIncrementalForm=True, always_use_moment_law=True),
         Law2_ScGeom_FrictPhys_CundallStrack()],  # the walls (ScGeom)
    ),
    NewtonIntegrator(damping=0.3, gravity=(0, 0, -9.81)),
]
O.dt = 0.5 * utils.PWaveTimeStep()
O.step()  # bonds are made on the first step, then the detection factor goes back to 1
aabb.aabbEnlargeFactor = -1
ig2.interactionDetectionFactor = -1
bonds = sum(1 for i in O.interactions if i.isReal and hasattr(i.phys, "cohesionBroken") and not i.phys.cohesionBroken)
O.run(W, True)
t0 = time.perf_counter()
O.run(K, True)
wall = time.perf_counter() - t0
real = sum(1 for i in O.interactions if i.isReal)
broken = sum(1 for i in O.interactions if i.isReal and hasattr(i.phys, "cohesionBroken") and i.phys.cohesionBroken)
print(f"yade {yade_config.version} threads {O.numThreads}: {N} spheres, {bonds} bonds at start, "
      f"{real} interactions, {broken} broken, dt {O.dt:.3g} s, {K} timed iterations in {wall:.3f} s")
print(f"ms per step {wall / K * 1e3:.3f}")
print(f"element-steps/s {N * K / wall:.4g}")
