"""Contact time of a meshed 4 cm concrete sphere on a concrete floor against Hertz.

The sphere (default concrete, unbreakable, restitution 1, friction 0, no gravity) arrives at 1 m/s on
a floor whose stiffness is the material's ``kn``; orientations from seeds 0, 1, ... Hertz for two
equal bodies (``E_eff = E / (2 (1 - nu^2))``, ``R_eff = R``, ``m_eff = m``):
``t_H = 2.87 (m^2 / (R E_eff^2 v))^(1/5)`` = 0.192 ms. Contact time from the first to the last step
with a floor force (:func:`granwarp.validate.floor_impact`), step 0.6 of the critical one (the same
ratios to two decimals as at the default 0.3: checked on 1 cm tets, seeds 0 - 2).

Cases: the overlap-volume law with its default, lattice-tied ``kn = beam_young / h`` on 1 cm tets (six
orientations), 7.5 mm and 5 mm tets (three each), and on 1 cm tets the overlap-volume law at
``0.1 E/h`` and the common plane at its default ``0.1 E/h`` (three each).

Writes validation/results/contact_time.json. Run: nice python validation/contact_time.py
(about 8 minutes on 2 CPU cores)
"""

import time

import numpy as np
from common import log, save, setup

DIAMETER, YOUNG, POISSON, DENSITY = 0.04, 30.0e9, 0.2, 2400.0
CASES = (  # (label, law, mesh m, kn / (E / h) or None for the default, seeds)
    ("overlap volume, default kn", "overlap_volume", 0.01, None, range(6)),
    ("overlap volume, default kn", "overlap_volume", 0.0075, None, range(3)),
    ("overlap volume, default kn", "overlap_volume", 0.005, None, range(3)),
    ("overlap volume, 0.1 E/h", "overlap_volume", 0.01, 0.1, range(3)),
    ("common plane, default kn (0.1 E/h)", "common_plane", 0.01, None, range(3)),
)


def mean_beam_length(mesh):
    from granwarp import config as config_mod
    from granwarp.scene import build_scene

    raw = {"simulation": {"device": "cpu", "duration": 1.0, "gravity": [0, 0, 0], "block_contact": False},
           "material": {"unbreakable": True}, "grains": {"diameter": DIAMETER, "mesh_size": mesh, "centers": [[0, 0, 0.05]]},
           "output": {"frames": 0}}  # fmt: skip
    return float(np.mean(build_scene(config_mod.validate(raw), "cpu").model.host["beam_rest_length"]))


def main():
    setup()
    from granwarp.validate import floor_impact, hertz_contact_time

    t_h = hertz_contact_time(DIAMETER, YOUNG, POISSON, DENSITY, 1.0)
    rows = []
    for label, law, mesh, ratio, seeds in CASES:
        kn = None if ratio is None else ratio * YOUNG / mean_beam_length(mesh)
        for seed in seeds:
            t0 = time.time()
            r = floor_impact(diameter=DIAMETER, mesh_size=mesh, restitution=1.0, friction=0.0, young=YOUNG, seed=seed,
                             after=0.05, dt_safety=0.6, contact_law=law, contact_stiffness=kn)  # fmt: skip
            rows.append({"case": label, "law": law, "mesh_size": mesh, "seed": seed, "contact_time": r.contact_time,
                         "hertz_ratio": r.contact_time / t_h, "dt": r.dt, "steps": r.steps})  # fmt: skip
            log(f"{label}, {mesh * 1e3:g} mm, seed {seed}: {r.contact_time * 1e3:.3f} ms = {r.contact_time / t_h:.2f} Hertz, dt {r.dt:.3g} s ({time.time() - t0:.0f} s)")
    save("contact_time", {"hertz_time": t_h, "velocity": 1.0, "diameter": DIAMETER, "rows": rows})


if __name__ == "__main__":
    main()
