"""Convergence studies at scale: many initial poses, several variants, run in chunks on Dask,
kept as a resumable Parquet dataset and summarised as an atlas (``omniservo sweep`` /
``omniservo atlas``, :func:`omniservo.sweep`, :func:`omniservo.load_sweep`)."""
