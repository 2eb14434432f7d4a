"""Pure risk logic over numpy arrays: taxonomy, risk tables, risk maps, rendering and metrics.

Nothing in this package imports a web framework or a database layer.
"""
