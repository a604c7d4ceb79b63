"""The calibration cache: where calibrated beam parameters are looked up and stored.

Results are cached as JSON in :func:`granwarp.mesh.default_cache_dir`, keyed by everything they
depend on; ``granwarp/calibrations.json`` ships the examples' materials and mesh sizes. A config
with ``[material] calibrated = true`` takes its beam parameters from here
(:func:`resolve_material`), without running anything.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path

from ..errors import ConfigError, MeshError
from ..lattice import lattice_beam_stiffness
from ..material import Material, material_of
from ..mesh import _gmsh_version, default_cache_dir
from ..output import strict_json

#: bump when the calibration recipe changes, so stale cached results are not reused
CALIBRATION_REVISION = 2

#: default cube side in mesh sizes (the interior region then holds several blocks across)
DEFAULT_SIDE_CELLS = 8.0


def _gmsh_version_or_none():
    """The installed gmsh's version, or None where gmsh is absent (a GPU node meshing from the cache)."""
    try:
        return _gmsh_version()
    except MeshError:
        return None


def cache_file(kind: str, params: dict, cache_dir=None) -> tuple[Path, str]:
    params = dict(params, kind=kind, revision=CALIBRATION_REVISION, gmsh=_gmsh_version_or_none())
    key = json.dumps(params, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return folder / f"calibration_{kind}_{digest}.json", key


#: calibrations shipped with granwarp (``granwarp/calibrations.json``): the examples' materials and
#: mesh sizes, so that ``calibrated = true`` runs on a clean checkout. Each entry holds the ``kind``,
#: the ``params`` of the cache key without the gmsh version (meshes of other gmsh versions differ in
#: detail, not in statistics), the ``result`` and its ``source`` (command, device, gmsh version).
PACKAGED_CALIBRATIONS = Path(__file__).resolve().parents[1] / "calibrations.json"
#: the stiffness source of beams left unset in an uncalibrated material (the built-in lattice table)
LATTICE_SOURCE = "granwarp/lattice.py"


def _packaged_key(kind: str, params: dict) -> str:
    return json.dumps(dict(params, kind=kind, revision=CALIBRATION_REVISION), sort_keys=True)


def _read_packaged(kind: str, params: dict):
    """The shipped calibration for ``params`` (a dict as for :func:`cache_file`), or None."""
    try:
        entries = json.loads(PACKAGED_CALIBRATIONS.read_text())["entries"]
    except (OSError, ValueError, KeyError):
        return None
    key = _packaged_key(kind, params)
    for entry in entries:
        if _packaged_key(entry["kind"], entry["params"]) == key:
            return entry["result"]
    return None


def lookup(kind: str, params: dict, cache_dir=None):
    """A calibration result from the user's cache (same gmsh version), else the shipped table, else None."""
    return lookup_with_source(kind, params, cache_dir)[0]


def lookup_with_source(kind: str, params: dict, cache_dir=None):
    """``(result, source)``: :func:`lookup`'s result and where it was found (the cache file's path or
    ``granwarp/calibrations.json``); ``(None, None)`` when nowhere."""
    path, key = cache_file(kind, params, cache_dir)
    found = _read_json(path, key)
    if found is not None:
        return found, str(path)
    found = _read_packaged(kind, params)
    return (found, "granwarp/calibrations.json") if found is not None else (None, None)


def _read_json(path: Path, key: str):
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        warnings.warn(f"ignoring unreadable calibration cache {path} ({exc})", stacklevel=3)
        return None
    return data.get("result") if data.get("key") == key else None


def write_result(path: Path, key: str, result: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            f.write(strict_json({"key": key, "result": result}, indent=1))  # NaN / inf as null
        os.replace(tmp, path)
    except OSError as exc:
        warnings.warn(f"could not write calibration cache {path} ({exc})", stacklevel=3)


# --------------------------------------------------------------------------- strength inverse
def stiffness_params(mesh_size: float, kappa: float = 0.9, side: float | None = None) -> dict:
    """The parameters a stiffness calibration depends on (besides the target Poisson ratio)."""
    side = DEFAULT_SIDE_CELLS * mesh_size if side is None else side
    return {"mesh_size": float(mesh_size), "side": float(side), "kappa": float(kappa)}


_STRENGTH_KEYS = ("density", "young", "poisson", "tensile_strength", "shear_strength", "friction", "restitution", "contact_stiffness", "shear_stiffness_ratio", "beam_damping", "beam_young", "beam_poisson")

#: material keys that change the bond law; in a strength key only when set
_BOND_LAW_KEYS = ("fracture_energy", "weibull_modulus")
#: the bond failure criterion's keys and the values the shipped calibrations were made with; in a
#: strength key only when they differ
_BOND_CRITERION_LEGACY = {"bond_friction": 0.0, "bond_moment_factor": 1.0}


def strength_params(material: dict, diameter: float, mesh_size: float) -> dict:
    """What a strength calibration depends on: the material (its stiffness calibration included)
    and the sphere. The rig (default :data:`CRUSH_DEFAULTS`; the revision covers it) and the
    orientations used are stored with the result. The bond law's keys (``fracture_energy``,
    ``weibull_modulus``) join the key only when set, so the brittle calibrations keep their keys."""
    mat = {k: material.get(k) for k in _STRENGTH_KEYS}
    mat.update({k: material[k] for k in _BOND_LAW_KEYS if material.get(k)})  # 0 or unset: brittle, identical bonds
    # the bonds' failure criterion: in the key where it is not the one the shipped calibrations used
    for key, legacy in _BOND_CRITERION_LEGACY.items():
        value = material.get(key)
        if value is not None and float(value) != legacy:
            mat[key] = float(value)
    # the crush loads the grain through its contacts: another contact law is another calibration
    # (the default law stays out of the key, so the shipped calibrations keep theirs)
    law = material.get("contact_law") or "common_plane"
    if law != "common_plane":
        mat["contact_law"] = law
    return {"material": mat, "diameter": float(diameter), "mesh_size": float(mesh_size)}



# --------------------------------------------------------------------------- config level
def grain_diameter(cfg: dict) -> float:
    g = cfg.grains
    if g.shape != "sphere":
        raise ConfigError("the strength calibration crushes a sphere: it needs grains.shape = \"sphere\" (give the beam strengths by hand for mesh files)")
    return g.diameter



def resolve_material(cfg) -> tuple[Material, dict]:
    """The :class:`granwarp.material.Material` a run of ``cfg`` uses, and where its beam parameters
    came from.

    With ``[material] calibrated = true`` the beam parameters left unset are filled from the
    calibration cache (:func:`lookup_with_source`); ConfigError when nothing is cached for this mesh
    and material. The second value maps ``"stiffness"`` and ``"strength"`` to ``"config"`` (given
    in the configuration), a cache path, ``"granwarp/calibrations.json"``, ``"granwarp/lattice.py"``
    (not calibrated: the stiffness of the built-in elastic lattice) or ``"material"`` (not
    calibrated: the beams take the material's strengths)."""
    material = material_of(cfg.material)
    source = {"stiffness": "material", "strength": "material"}
    if material.beam_young is not None and material.beam_poisson is not None:
        source["stiffness"] = "config"
    if material.beam_tensile_strength is not None and material.beam_shear_strength is not None:
        source["strength"] = "config"
    if not cfg.material.calibrated:
        if source["stiffness"] != "config":
            material.validate()  # a Poisson ratio the lattice table covers
            young, nu = lattice_beam_stiffness(material.young, material.poisson)
            material.beam_young = young if material.beam_young is None else material.beam_young
            material.beam_poisson = nu if material.beam_poisson is None else material.beam_poisson
            source["stiffness"] = LATTICE_SOURCE
        return material, source
    h = cfg.grains.mesh_size
    hint = "run 'granwarp calibrate CONFIG' first (or give material.beam_young etc. explicitly)"
    if material.beam_young is None or material.beam_poisson is None:
        params = dict(stiffness_params(h, material.shear_coefficient), poisson=round(float(material.poisson), 6), tol=1.0e-3)
        found, source["stiffness"] = lookup_with_source("stiffness", params)
        if found is None:
            raise ConfigError(f"material.calibrated = true but no stiffness calibration is cached for mesh size {h:g} m and poisson {material.poisson:g}; {hint}")
        if material.beam_young is None:
            material.beam_young = material.young / found["young_ratio"]
        if material.beam_poisson is None:
            material.beam_poisson = found["beam_poisson"]
    if material.beam_tensile_strength is None or material.beam_shear_strength is None:
        m = dict(dataclasses.asdict(cfg.material), beam_young=material.beam_young, beam_poisson=material.beam_poisson)
        found, source["strength"] = lookup_with_source("strength", strength_params(m, grain_diameter(cfg), h))
        if found is None:
            raise ConfigError(f"material.calibrated = true but no strength calibration is cached for this material and a {cfg.grains.diameter:g} m sphere at mesh size {h:g} m; {hint}")
        if material.beam_tensile_strength is None:
            material.beam_tensile_strength = found["beam_tensile_strength"]
        if material.beam_shear_strength is None:
            material.beam_shear_strength = found["beam_shear_strength"]
    return material, source
