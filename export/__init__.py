"""mapless.export: checkpoint → self-describing, numerically verified ONNX policy.

Modules:
    exporter  ``export_checkpoint`` / ``check_export``: the graph, the metadata, atomic write.
    parity    PyTorch vs onnxruntime parity on states from the simulator, the contract's
              bounds and real bags.
    sources   the three state sources.
    metadata  building the ``metadata_props`` (keys are defined in
              :mod:`mapless.runtime.onnx_policy`, the reader).
    cli       ``mapless export``;  inspect  ``mapless inspect``.

Importing this package imports nothing heavy; import the submodules you need.
"""

from mapless.export.errors import ExportError

__all__ = ["ExportError"]
