"""The bonded-block material: every parameter declared once, with its unit, default and meaning.

The ``[material]`` section of a configuration is this dataclass plus ``calibrated``
(:class:`granwarp.config.MaterialConfig`); :class:`granwarp.builder.ModelBuilder` takes it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from . import checks as ck
from .checks import setting
from .errors import ConfigError
from .lattice import LATTICE_KAPPA, LATTICE_STIFFNESS, lattice_beam_stiffness

#: the normal contact laws (``material.contact_law``); ``Model.contact_law`` is the index here
CONTACT_LAWS = ("common_plane", "overlap_volume")


@dataclass(kw_only=True)
class Material:
    """Bonded-block material (SI). Defaults are a plain concrete.

    ``beam_young``, ``beam_poisson``, ``beam_tensile_strength`` and ``beam_shear_strength`` are the
    beams' own parameters (given, or from ``granwarp calibrate``, :mod:`granwarp.calibration`).
    Unset, the beams' stiffness is the built-in elastic lattice's (:mod:`granwarp.lattice`: the mesh
    then has the material's E and nu) and their strengths are the material's.
    """

    density: float = setting(2400.0, ck.positive, "kg/m^3", "density of the grains' solid")
    young: float = setting(30.0e9, ck.positive, "Pa", "Young's modulus of the material (of the beams when not calibrated)")
    poisson: float = setting(0.2, ck.poisson, "", "Poisson ratio of the material, in (-1, 0.5)")
    tensile_strength: float = setting(3.0e6, ck.positive, "Pa", "tensile strength of the material (of the beams when not calibrated)")
    shear_strength: float = setting(9.0e6, ck.positive, "Pa", "shear strength of the material (of the beams when not calibrated)")
    friction: float = setting(0.5, ck.non_negative, "", "Coulomb friction coefficient of block-block contacts")
    restitution: float = setting(0.5, ck.restitution, "", "coefficient of restitution of the contacts, in (0, 1]")
    contact_stiffness: float | None = setting(
        None, ck.optional(ck.positive), "Pa/m",
        "normal contact stiffness kn per unit contact area; unset: beam_young / h under the overlap-volume law "
        "(a face pressed flat is as stiff as the bond across it), 0.1 young / h under the common plane; "
        "h the mean beam length",
    )
    shear_stiffness_ratio: float | None = setting(
        None, ck.optional(ck.non_negative), "", "tangential over normal contact stiffness ks/kn; unset: 1 / (2 (1 + poisson))"
    )
    contact_law: str = setting(
        "overlap_volume", ck.choice(*CONTACT_LAWS), "",
        "normal contact law: common_plane (kn A d on the common plane) or overlap_volume "
        "(the potential kn V d / 2 of the overlap volume V and the depth d of the vertices inside: conserves energy)",
    )
    beam_damping: float = setting(0.05, ck.below_one, "", "damping ratio of each beam's axial mode (stiffness-proportional)")
    shear_coefficient: float = setting(0.9, ck.positive, "", "Timoshenko shear coefficient kappa of the circular beam section")
    unbreakable: bool = setting(False, ck.boolean, "", "true: no beam ever breaks")
    beam_young: float | None = setting(
        None, ck.optional(ck.positive), "Pa",
        "Young's modulus of the beams; unset: the built-in elastic lattice's, so that the mesh has the material's E "
        "(granwarp/lattice.py; or a calibration)",
    )
    beam_poisson: float | None = setting(
        None, ck.optional(ck.beam_poisson), "",
        "beam shear parameter: G_beam = beam_young / (2 (1 + beam_poisson)); a lattice parameter that may exceed 0.5; "
        "unset: the built-in elastic lattice's, so that the mesh has the material's nu",
    )
    beam_tensile_strength: float | None = setting(None, ck.optional(ck.positive), "Pa", "tensile strength of the beams (from a calibration)")
    beam_shear_strength: float | None = setting(None, ck.optional(ck.positive), "Pa", "shear strength of the beams (from a calibration)")
    fracture_energy: float | None = setting(
        100.0, ck.optional(ck.non_negative), "J/m^2",
        "fracture energy G_f of the bonds: past its strength a beam softens linearly to zero stress at the opening "
        "2 G_f / tensile strength (crack band: the energy per crack area is G_f at any mesh size); 0: brittle bonds",
    )
    bond_friction: float = setting(
        0.7, ck.non_negative, "",
        "internal friction coefficient of the bonds (Mohr-Coulomb): a beam's shear strength is its shear strength plus "
        "this times the compressive axial stress across it; 0: the shear strength alone (0.7 with 0.3 below: a sphere "
        "crushes at the Hiramatsu-Oka load at 7.5 and 5 mm tets, docs/validation.md)",
    )
    bond_moment_factor: float = setting(
        0.3, ck.unit_interval, "",
        "moment contribution factor beta of the bonds' strength (as the parallel bonds of bonded-particle models): "
        "the bending and twisting moments add beta times their edge stress to the tensile and shear stresses; 1: all of it",
    )
    weibull_modulus: float | None = setting(
        None, ck.optional(ck.positive), "",
        "Weibull modulus m of the bond strengths: each beam's tensile and shear strength times one Weibull(m) factor "
        "of mean 1, drawn from simulation.seed; unset: every beam has the same strengths",
    )

    def validate(self, prefix="material"):
        """Raise ConfigError naming the first invalid field."""
        ck.check_fields(self, prefix)
        if self.beam_young is None or self.beam_poisson is None:
            lo, hi = LATTICE_STIFFNESS[0][0], LATTICE_STIFFNESS[-1][0]
            if not lo <= self.poisson <= hi:
                raise ConfigError(
                    f"{prefix}.poisson = {self.poisson:g} is outside what the tet lattice reaches ({lo:g} to {hi:g}): "
                    f"set it inside, or give {prefix}.beam_young and {prefix}.beam_poisson"
                )
            if self.shear_coefficient != LATTICE_KAPPA:
                raise ConfigError(
                    f"{prefix}.shear_coefficient = {self.shear_coefficient:g} needs the beams' own {prefix}.beam_young and "
                    f"{prefix}.beam_poisson (granwarp calibrate): the built-in lattice table is for {LATTICE_KAPPA:g}"
                )

    @property
    def shear_modulus(self) -> float:
        return self.young / (2.0 * (1.0 + self.poisson))

    @property
    def beam_modulus(self) -> float:
        """Young's modulus of the beams (Pa): ``beam_young``, else the elastic lattice's
        (:func:`granwarp.lattice.lattice_beam_stiffness`: the mesh then has the material's E)."""
        return self._lattice()[0] if self.beam_young is None else self.beam_young

    @property
    def beam_poisson_ratio(self) -> float:
        """The beams' Poisson parameter: ``beam_poisson``, else the elastic lattice's (the mesh then
        has the material's nu)."""
        return self._lattice()[1] if self.beam_poisson is None else self.beam_poisson

    @property
    def beam_shear_modulus(self) -> float:
        """Shear modulus of the beams (Pa) from :attr:`beam_modulus` and :attr:`beam_poisson_ratio`."""
        return self.beam_modulus / (2.0 * (1.0 + self.beam_poisson_ratio))

    def _lattice(self) -> tuple[float, float]:
        return lattice_beam_stiffness(self.young, self.poisson)


#: the names of the material parameters, in declaration order
MATERIAL_FIELDS = tuple(f.name for f in fields(Material))


def material_of(obj) -> Material:
    """The :class:`Material` part of ``obj`` (a Material, a subclass such as the config's section, or a dict)."""
    get = obj.get if isinstance(obj, dict) else lambda k, d=None: getattr(obj, k, d)
    defaults = Material()
    return Material(**{k: get(k, getattr(defaults, k)) for k in MATERIAL_FIELDS})


def restitution_damping_ratio(e: float) -> float:
    """Damping ratio of a linear spring-dashpot whose rebound has restitution ``e`` (0 < e <= 1), if it
    pulled until the overlap is zero (the sphere deposit's law, :mod:`granwarp.packing`)."""
    if e >= 1.0:
        return 0.0
    le = np.log(e)
    return float(-le / np.sqrt(np.pi**2 + le**2))


def energy_dashpot_restitution(factor: float) -> float:
    """Restitution of a contact whose normal force is ``max(0, F_s (1 + chi d' / v_ref))`` with
    ``v_ref = sqrt(d'^2 + 2 U / M)`` (``d'`` the approach rate, ``U`` the spring's energy, ``chi`` =
    ``factor``), for *any* elastic spring ``F_s(d)``: in the variables ``E = M d'^2 / 2 + U`` and
    ``r = U / E`` the rebound is ``d ln E / dr = -chi s / (1 + chi r s)`` on loading (r: 0 -> 1) and
    ``chi s / (1 - chi r s)`` on unloading, or ``1 / (1 - r)`` where the force is clamped at zero
    (``chi s > 1``), with ``s = sqrt(1 - r)``, so ``e^2 = E_end / E_0`` depends on ``chi`` alone."""
    chi = float(factor)
    if chi <= 0.0:
        return 1.0
    r = np.linspace(0.0, 1.0, 20001)
    s = np.sqrt(1.0 - r)
    load = chi * s / (1.0 + chi * r * s)
    with np.errstate(divide="ignore"):
        unload = np.where(chi * s <= 1.0, chi * s / np.maximum(1.0 - chi * r * s, 1.0e-300), 1.0 / np.maximum(1.0 - r, 1.0e-300))
    integral = np.sum(0.5 * (load[1:] + load[:-1] + unload[1:] + unload[:-1]) * np.diff(r))
    return float(np.exp(-0.5 * integral))


def restitution_damping_factor(e: float) -> float:
    """Damping factor ``chi`` of the contact dashpot for the restitution ``e`` (0 < e <= 1), the
    inverse of :func:`energy_dashpot_restitution`: 0.2 -> 2.43, 0.5 -> 0.964, 0.8 -> 0.332."""
    if e >= 1.0:
        return 0.0
    e = float(e)
    lo, hi = 0.0, 1.0
    while energy_dashpot_restitution(hi) > e:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if energy_dashpot_restitution(mid) > e else (lo, mid)
    return float(0.5 * (lo + hi))
