"""The inference engine: model cards, pre/post-processing, tiling and backends (ONNX Runtime, torch).

It works on numpy arrays and paths only: no web framework, no database.
"""
