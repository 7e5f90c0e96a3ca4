"""Validation of mfsim against analytic and experimental references.

* :mod:`mfsim.validation.sim`: run a scene dict in-process and keep snapshots;
* :mod:`mfsim.validation.units`: kernel-sum rest density <-> lattice spacing <-> physical
  density, and the scene <-> SI unit mapping;
* :mod:`mfsim.validation.measure`: interface heights, radius and roundness, surge front,
  growth rates, rise velocity;
* :mod:`mfsim.validation.calibration`: the stiffness for a target compression of a scene's
  hydrostatic column, the one stability test and the stable-dt bisection (``mfsim calibrate``);
* :mod:`mfsim.validation.cases`: the six cases, each a scene under ``configs/validation/``,
  a measurement and a reference with a tolerance (run by ``scripts/validate.py``);
* :mod:`mfsim.validation.stratification`: heavy fluid seeded on top of light, in both mass
  models: layer order, interface height, trapped particles, largest stable dt (run by
  ``scripts/stratification.py``);
* :mod:`mfsim.validation.tension`: the mechanical pressure of a DDR step (docs/method.md
  (M21)), the Laplace fit of the effective surface tension and ``effective_sigma``, drop
  oscillations (run by ``scripts/surface_tension.py``).
"""
