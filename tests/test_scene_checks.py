"""Scene checks before a run: starting overlaps of grains with walls and with each other, the block
budget refused before meshing, and Ctrl-C during meshing."""

import itertools
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import DEVICES

import granwarp as gw
import granwarp.mesh as mesh_mod
from granwarp import scene
from granwarp import scene_checks as sc
from granwarp.cli import main
from granwarp.config import validate
from granwarp.errors import ConfigError
from granwarp.geometry import neighbour_pairs
from granwarp.mesh import instance_grains, mesh_sphere
from granwarp.packing import settle_grains

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
FLOOR = [{"name": "floor", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}]


def _config(grains, walls=FLOOR, **sections):
    """A resolved config of coarse 4 cm spheres (or the given grains) above ``walls``."""
    raw = {"simulation": {"duration": 1.0e-5}, "grains": {"diameter": 0.04, "mesh_size": 0.01, **grains}, "walls": walls}
    raw.update(sections)
    return validate(raw)


def _refusal(cfg, device="cpu"):
    with pytest.raises(ConfigError) as info:
        scene.build_model(cfg, device)
    message = str(info.value)
    assert "\n" not in message
    return message


def _depth(message):
    """The depth (m) a refusal reports."""
    found = re.search(r"([0-9.e+-]+) m (?:deep in|outside the container)|overlap by ([0-9.e+-]+) m", message)
    assert found, message
    return float(found.group(1) or found.group(2))


class _Built(Exception):
    """Raised instead of finalizing a model: the scene passed its checks."""


@pytest.fixture
def no_finalize(monkeypatch):
    """build_model stops where it would finalize the model (the scene checks are done by then)."""

    def finalize(self, device="cpu"):
        raise _Built

    monkeypatch.setattr(scene.ModelBuilder, "finalize", finalize)


def _cube_file(tmp_path, side=0.02, cells=3):
    """A cube of edge ``side`` (m) cut into ``cells``^3 cubes of 6 tets each, written as a .vtu."""
    import meshio

    n = cells + 1
    grid = np.stack(np.meshgrid(*[np.linspace(0.0, side, n)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)

    def vid(i, j, k):
        return (i * n + j) * n + k

    tets = []
    for i, j, k in itertools.product(range(cells), repeat=3):
        for order in itertools.permutations(range(3)):  # Kuhn's subdivision: conforming across cells
            corner = [i, j, k]
            path = [vid(*corner)]
            for axis in order:
                corner[axis] += 1
                path.append(vid(*corner))
            tets.append(path)
    path = tmp_path / "cube.vtu"
    meshio.write(path, meshio.Mesh(grid, [("tetra", np.array(tets))]))
    return str(path)


# --------------------------------------------------------------------------- walls


def test_refuse_sphere_half_in_the_floor():
    """Refuse a sphere whose centre lies on the floor, naming the grain, the wall and the depth."""
    message = _refusal(_config({"centers": [[0.0, 0.0, 0.0]]}))
    assert "grain 0 (grains.centers[0])" in message and "'floor'" in message
    assert 0.018 < _depth(message) <= 0.0201


def test_refuse_sphere_entirely_below_the_floor():
    """Refuse a sphere wholly behind the floor plane: its depth is that of its deepest vertex."""
    message = _refusal(_config({"centers": [[0.0, 0.0, -0.5]]}))
    assert "'floor'" in message
    assert _depth(message) == pytest.approx(0.52, abs=0.001)


def test_refuse_grains_overlapping_by_three_quarters():
    """Refuse two spheres 0.25 d apart (75% overlap), naming both grains and the depth."""
    message = _refusal(_config({"centers": [[0.0, 0.0, 0.05], [0.01, 0.0, 0.05]]}))
    assert "grains 0 and 1" in message
    assert 0.027 < _depth(message) <= 0.0301


def test_refuse_mesh_file_cube_dipping_into_the_floor_under_random_orientation(tmp_path, no_finalize):
    """Refuse a grains.mesh_file cube resting on the floor once the default random orientation tilts
    it; accept the same cube unrotated and a rotated one raised by its vertex radius."""
    cube = _cube_file(tmp_path)
    grains = {"shape": "file", "mesh_file": cube, "centers": [[0.0, 0.0, 0.0101]]}
    message = _refusal(_config(grains))
    assert "grain 0" in message and "'floor'" in message
    assert 0.001 < _depth(message) < 0.0074  # at most the half diagonal minus the half side
    for extra in ({"orientation": "identity"}, {"centers": [[0.0, 0.0, 0.0175]]}):
        with pytest.raises(_Built):
            scene.build_model(_config({**grains, **extra}), "cpu")


def test_refuse_cubes_that_overlap_and_accept_cubes_that_touch(tmp_path, no_finalize):
    """Refuse two mesh_file cubes 0.25 side apart (depth 0.75 side), and two randomly turned cubes a side
    apart (their corners cross); accept unrotated cubes face to face."""
    cube = _cube_file(tmp_path)
    grains = {"shape": "file", "mesh_file": cube, "orientation": "identity"}
    message = _refusal(_config({**grains, "centers": [[0.0, 0.0, 0.0101], [0.005, 0.0, 0.0101]]}))
    assert "grains 0 and 1" in message and _depth(message) == pytest.approx(0.015, rel=1e-6)
    tilted = _config({**grains, "orientation": "random", "centers": [[0.0, 0.0, 0.05], [0.0201, 0.0, 0.05]]})
    assert 1e-3 < _depth(_refusal(tilted)) < 0.0074
    with pytest.raises(_Built):
        scene.build_model(_config({**grains, "centers": [[0.0, 0.0, 0.0101], [0.0201, 0.0, 0.0101]]}), "cpu")


def test_refuse_grain_outside_the_container_and_through_the_plate():
    """Refuse a grain through a container side (named, 'outside the container') and one above an
    explicit plate position."""
    box = {"lower": [0.0, 0.0, 0.0], "upper": [0.08, 0.04, 0.2]}
    message = _refusal(_config({"centers": [[0.07, 0.02, 0.0201]]}, walls=[], container=box))
    assert "outside the container" in message and "'wall_x_max'" in message
    assert 0.009 < _depth(message) <= 0.0101  # 1 cm past the side, less the coarse mesh's inscribed gap
    plate = {"velocity": 0.1, "position": 0.03}
    assert "plate.position" in _refusal(_config({"centers": [[0.02, 0.02, 0.0201]]}, walls=[], container=box, plate=plate))


def test_settle_checks_after_settling_and_does_not_lift_grains(no_finalize):
    """Accept grains placed with gaps when grains.settle lowers them onto each other; still refuse a
    grain half in the floor (settling only lowers grains)."""
    stack = {"centers": [[0.0, 0.0, 0.03], [0.0, 0.0, 0.08]], "settle": True}
    with pytest.raises(_Built):
        scene.build_model(_config(stack), "cpu")
    assert "'floor'" in _refusal(_config({"centers": [[0.0, 0.0, 0.01]], "settle": True}))


def test_settling_never_lowers_a_grain_into_another():
    """Check that a large grain whose bottom is lower than a small neighbour's, but whose shoulder
    hangs over it, is lowered onto the small one and not through it."""
    big, small = mesh_sphere(0.04, 0.006), mesh_sphere(0.02, 0.004)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (1, 1))
    pa, ta, ga = instance_grains(big, [[0.0, 0.0, 0.05]], [1.0], quats)
    pb, tb, gb = instance_grains(small, [[0.029, 0.0, 0.042]], [1.0], quats)
    # on a floor at 2.2 cm the big grain's lowest point has 8 mm to fall, and it would stop in the small one
    points = settle_grains(np.vstack([pa, pb]), np.vstack([ta, tb + len(pa)]), np.concatenate([ga, gb + 1]), 0.022)
    shapes = [sc.GrainShape.of(big), sc.GrainShape.of(small)]
    moved = points[[0, len(pa)]] - np.vstack([pa[:1], pb[:1]])
    positions = np.array([[0.0, 0.0, 0.05], [0.029, 0.0, 0.042]]) + moved
    _, _, depth = sc.grain_overlaps(positions, [0, 1], shapes, np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)), 1e-9)
    assert len(depth) == 0, depth  # 0.45 mm deep when only grains lowered before were obstacles
    assert points[: len(pa), 2].min() > 0.025  # the big grain rests on the small one, above the floor


@pytest.mark.parametrize("device", DEVICES)
def test_examples_and_a_deposit_pass_the_scene_checks(tmp_path, monkeypatch, device):
    """Build the scene of every example but crush1000 (its deposit takes a minute on the CPU) and of a
    reduced crush1000 deposit (same grains and mesh, 40 of them) up to the model's finalize."""
    built = []

    def finalize(self, device="cpu"):
        built.append(len(self._points))
        raise _Built

    monkeypatch.setattr(scene.ModelBuilder, "finalize", finalize)
    for path in sorted(EXAMPLES.glob("*.toml")):
        if path.stem == "crush1000":
            over = ["packing.count=40", "container.upper=[0.16, 0.16, 1.0]"]
        else:
            over = []
        cfg = gw.load_config(path, overrides=over + [f'simulation.device="{device}"'])
        with pytest.raises(_Built):
            scene.build_model(cfg, device)
    assert len(built) == len(list(EXAMPLES.glob("*.toml")))


def test_tolerance_follows_grain_size_mesh_size_and_deposit():
    """Check the tolerances: the larger of 2e-3 of the grain size and 2% of the mesh size, and at
    least 1.01 times what a deposit left in the walls and between the grains."""
    assert sc.overlap_tolerances(0.04) == (pytest.approx(8e-5), pytest.approx(8e-5))
    assert sc.overlap_tolerances(0.04, mesh_size=0.01) == (pytest.approx(2e-4), pytest.approx(2e-4))
    wall, grain = sc.overlap_tolerances(0.04, {"max_wall_overlap": 1e-4, "max_grain_overlap": 2e-5})
    assert wall == pytest.approx(1.01e-4) and grain == pytest.approx(8e-5)


def test_accept_spheres_placed_by_nominal_radii_within_the_faceting(no_finalize):
    """Accept coarse spheres 1.5 mm closer than their diameter (their facets overlap by 0.13 mm, under
    2% of the mesh size); refuse them 3 mm closer."""
    with pytest.raises(_Built):
        scene.build_model(_config({"centers": [[-0.0192, 0.0, 0.1], [0.0192, 0.0, 0.103]]}, simulation={"duration": 1e-5, "seed": 2}), "cpu")
    assert "grains 0 and 1" in _refusal(_config({"centers": [[-0.0185, 0.0, 0.1], [0.0185, 0.0, 0.103]]}))


def test_overlap_check_of_a_thousand_grains_is_fast():
    """Check a 10 x 10 x 10 lattice of touching, randomly turned meshed spheres (2700 touching pairs
    measured vertex by vertex) in seconds, and find the one grain pushed into its neighbour."""
    template = mesh_sphere(0.04, 0.005)
    shape = sc.GrainShape.of(template)
    assert shape.outer > 0.02 > shape.inner > 0.0195
    k = np.arange(1000)
    centers = 0.04 * np.stack([k % 10, (k // 10) % 10, k // 100], axis=1).astype(float)
    quats = mesh_mod.random_quaternions(1000, np.random.default_rng(0))
    t0 = time.perf_counter()
    assert len(neighbour_pairs(centers, np.full(1000, shape.outer), -1e-6)[0]) == 2700
    i, j, depth = sc.grain_overlaps(centers, np.zeros(1000, int), [shape], quats, 1e-6)
    assert len(depth) == 0, depth.max()
    seconds = time.perf_counter() - t0
    centers[555, 0] -= 0.01
    i, j, depth = sc.grain_overlaps(centers, np.zeros(1000, int), [shape], quats, 8e-5)
    assert (i.tolist(), j.tolist()) == ([554], [555]) and 0.009 < depth[0] < 0.0101
    assert seconds < 10.0


def test_neighbour_pairs_match_all_pairs():
    """Check the hash-grid pairs against the all-pairs distances, for mixed radii and a negative reach."""
    rng = np.random.default_rng(3)
    centers = rng.random((300, 3)) * [1.0, 0.5, 2.0]
    radii = rng.uniform(0.02, 0.08, 300)
    for reach in (0.0, -0.01, 0.05):
        i, j = neighbour_pairs(centers, radii, reach)
        dist = np.linalg.norm(centers[:, None] - centers[None], axis=2)
        close = np.argwhere(np.triu(dist < radii[:, None] + radii[None] + reach, k=1))
        assert sorted(zip(i.tolist(), j.tolist())) == sorted(map(tuple, close.tolist()))


def test_cli_refuses_an_overlap_in_one_line(tmp_path, capsys):
    """Refuse a sphere half in the floor from the CLI: exit 2, one line."""
    path = tmp_path / "half.toml"
    path.write_text(textwrap.dedent("""
        [simulation]
        duration = 1.0e-5
        [grains]
        diameter = 0.04
        mesh_size = 0.01
        centers = [[0.0, 0.0, 0.0]]
        [[walls]]
        name = "floor"
        point = [0.0, 0.0, 0.0]
        normal = [0.0, 0.0, 1.0]
    """))
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("granwarp: error: grain 0") and "'floor'" in err[0]


# --------------------------------------------------------------------------- block budget


def test_refuse_a_too_fine_mesh_before_meshing(monkeypatch):
    """Refuse grains.mesh_size = 2e-4 (about 2e7 tets) at once, naming grains.mesh_size and
    simulation.max_blocks, without calling gmsh or the deposit."""

    def never(*args, **kwargs):
        raise AssertionError("meshing started")

    monkeypatch.setattr(mesh_mod, "_gmsh_in_child", never)
    monkeypatch.setattr(scene, "mesh_sphere", never)
    monkeypatch.setattr(sc, "default_max_blocks", lambda device: (6_000_000, "auto: a test budget"))
    cfg = _config({"centers": [[0.0, 0.0, 0.0201]], "mesh_size": 2e-4})
    t0 = time.perf_counter()
    message = _refusal(cfg)
    assert time.perf_counter() - t0 < 1.0
    assert "grains.mesh_size" in message and "simulation.max_blocks" in message and "1.83e+07" in message
    cfg.simulation.max_blocks = 20_000_000  # an explicit budget takes over from "auto"
    with pytest.raises(AssertionError, match="meshing started"):
        scene.build_model(cfg, "cpu")


def test_refuse_too_many_deposited_or_file_grains(tmp_path, monkeypatch):
    """Refuse a deposit by its grain count and diameters, and mesh_file grains by the file's tets times
    the grains, against an explicit simulation.max_blocks."""
    monkeypatch.setattr(scene, "grain_layout", lambda cfg: (_ for _ in ()).throw(AssertionError("deposit ran")))
    box = {"lower": [0.0, 0.0, 0.0], "upper": [0.4, 0.4, 1.0]}
    deposit = _config({"mesh_size": 0.005}, walls=[], container=box, packing={"count": 1000, "diameters": [0.036, 0.044]},
                      simulation={"duration": 1e-5, "max_blocks": 1_000_000})
    message = _refusal(deposit)
    assert "500 x" in message and "d = 0.036 m" in message and "d = 0.044 m" in message  # crush1000's two sizes
    blocks, _ = sc.estimate_blocks(deposit)
    assert 1.45e6 < blocks < 1.6e6  # crush1000: 1,502,500 blocks
    files = _config({"shape": "file", "mesh_file": _cube_file(tmp_path), "centers": [[0.0, 0.0, 0.1 * k] for k in range(10)]},
                    simulation={"duration": 1e-5, "max_blocks": 1000})
    assert "10 grains of 162 tets (grains.mesh_file)" in _refusal(files)


def test_block_estimate_matches_gmsh():
    """Check the sphere tet estimate against gmsh at three mesh sizes (within 5%)."""
    for d, h in ((0.04, 0.005), (0.04, 0.0025), (0.02, 0.002)):
        assert sc.estimate_sphere_tets(d, h) == pytest.approx(mesh_sphere(d, h).tet_count, rel=0.05)


def test_max_blocks_is_validated():
    """Accept "auto" and whole numbers (2e7 as an integer); refuse zero, fractions and words in one line."""
    assert _config({"centers": [[0, 0, 0.1]]}).simulation.max_blocks == "auto"
    assert _config({"centers": [[0, 0, 0.1]]}, simulation={"duration": 1e-5, "max_blocks": 2e7}).simulation.max_blocks == 20_000_000
    for bad in (0, 1.5, "many", True):
        with pytest.raises(ConfigError, match="simulation.max_blocks"):
            _config({"centers": [[0, 0, 0.1]]}, simulation={"duration": 1e-5, "max_blocks": bad})


def test_auto_budget_follows_the_free_memory(monkeypatch):
    """Check that "auto" divides the available host memory by the bytes per block."""
    monkeypatch.setattr(sc, "_available_host_memory", lambda: 8_000_000_000)
    blocks, how = sc.default_max_blocks("cpu")
    assert blocks == 8_000_000_000 // sc.HOST_BYTES_PER_BLOCK and "8 GB" in how
    monkeypatch.setattr(sc, "_available_host_memory", lambda: None)
    assert sc.default_max_blocks("cpu")[0] == sc.FALLBACK_MAX_BLOCKS


# --------------------------------------------------------------------------- Ctrl-C


def _children(pid):
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to see the mesher")
def test_ctrl_c_interrupts_meshing(tmp_path):
    """Send SIGINT to a CLI run while gmsh meshes a fine sphere (minutes of work): exit 130 within a
    few seconds, the mesher process gone, nothing cached."""
    config = tmp_path / "fine.toml"
    config.write_text(textwrap.dedent("""
        [simulation]
        duration = 1.0e-5
        max_blocks = 100000000
        [grains]
        diameter = 0.04
        mesh_size = 0.0004
        centers = [[0.0, 0.0, 0.1]]
    """))
    env = dict(os.environ, GRANWARP_CACHE=str(tmp_path / "cache"), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "granwarp.cli", "run", str(config), "--out", str(tmp_path / "out"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120.0
        while not _children(proc.pid):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "meshing did not start within 120 s"
            time.sleep(0.05)
        mesher = _children(proc.pid)[0]
        time.sleep(1.0)  # well inside gmsh's generate(3)
        assert proc.poll() is None
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15.0)
        waited = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert waited < 5.0
    assert "interrupted" in err
    assert not Path(f"/proc/{mesher}").exists() or "Z" in Path(f"/proc/{mesher}/stat").read_text().split()[2]
    assert not list((tmp_path / "cache").glob("*.npz"))
