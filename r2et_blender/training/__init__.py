"""Training of the R²ET networks (both stages) on the project's cached data.

``python -m r2et_blender.training --preset cpu --out runs/NAME`` (also
``python -m r2et_blender train ...``); see :mod:`.cli`, :class:`.trainer.Trainer`,
:class:`.config.TrainConfig` and :mod:`.losses`. Needs torch (imported by the submodules).
"""
