"""Historian exports: read and check a CSV/Parquet export, resample it, analyse it."""
