"""The R²ET network: its configuration (:mod:`.config`), weights files (:mod:`.weights_format`,
:mod:`.model_io`), the torch networks (:mod:`.torch_networks`, :mod:`.torch_model`) and their
numpy twin (:mod:`.numpy_networks`), the inference around them (:mod:`.inference`), the
retargeting methods with one cache of loaded weights (:mod:`.methods`) and the one table of
variants (:mod:`.variants`).

Importing this package imports nothing (no torch, no registration); only ``torch_*`` and
``model_io`` need PyTorch, and the add-on never imports them without it.
"""
