"""Monte Carlo sweeps: thousands of runs of one spec, on local cores or a Dask cluster.

``spec`` (the TOML spec; ``draws``: its draw kinds; ``checks``: its values against
RunConfig) -> ``runner`` (``backends``: local processes, or ``cluster``: a Dask client,
each running ``case``; the ``journal``) -> ``results`` (the Parquet table) -> ``report``
(summary from ``facts``, ``figures``; ``command`` reproduces a case). Only ``refgov.cli``
imports this package; it uses the public API (``RunConfig``, ``run``, ``rundir``).
"""
