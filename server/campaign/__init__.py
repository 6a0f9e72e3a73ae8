"""Test campaigns: a campaign file's runs (a base, a matrix of variations, extra cases) run as Dask tasks on
this machine or on a cluster, judged by their expectations, kept per run so a rerun resumes, and gathered
into results.parquet and report.html. `runner.run_campaign` is the entry point for the CLI and the service."""
