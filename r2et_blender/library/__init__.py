"""Retargeting a studio's motion library (clips × characters) on a dask cluster: a tool of the
repository (``python -m r2et_blender library``), not part of the add-on (the extension zip leaves
it out). Modules: :mod:`.inputs` (the pairs and settings), :mod:`.records` (task keys, output
names, sidecar records), :mod:`.tasks` (the worker side), :mod:`.cluster` (dask),
:mod:`.run` (one run on the client), :mod:`.report` (the results table), :mod:`.cli`.
See docs/cluster.md.
"""
