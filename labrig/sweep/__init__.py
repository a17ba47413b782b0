"""``labrig sweep``'s parts: Monte Carlo robustness of control laws on whole-stack virtual slews.

``spec`` (the sweep file → ``Sweep``), ``draw`` (one sample's parameters from the seed and the
sample's index), ``run`` (one sample × law: a virtual slew through ``labrig.loop.SlewLoop``, one
row), ``store`` (the rows' Parquet files, resume), ``runners`` (serial, and Dask: a local cluster
or a scheduler's), ``summary`` (per law: median, p5, p95, interlock and failure rates).
"""
