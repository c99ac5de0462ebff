"""Sweeps: experiment trials or study re-scorings over axes of settings, on Dask.

``spec`` (the TOML spec, validated), ``cells`` (the axes expanded into cells named by
content hashes), ``compute`` (what a worker runs), ``columns`` (the settings each row ran with),
``code`` (the hash of the code that computes cells), ``results`` (the sweep folder:
Parquet parts, DuckDB view, lock), ``run`` (the fan-out), ``report`` (tables, figures).
"""
