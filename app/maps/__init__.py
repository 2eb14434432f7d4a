"""The map engine: what is drawn from a media's stored files (images, class masks, confidence, probabilities)
with numpy and the risk logic, and no database session: the preview pyramid, the risk and class layers and
their shares, landing zones, the ground scale, superpixels and GrabCut. Services pass the rows in (read for
their fields, :mod:`app.maps.records`; never queried or written) and the risk-table value
(:class:`app.risk.tables.RiskTable`), and own the transactions; the map engine imports the core (``app.risk``,
``app.ml``, ``app.storage``, ``app.imaging``), never the ORM, services, jobs, routes or the database layer
(tests/test_layering.py)."""
