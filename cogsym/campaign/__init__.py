"""Campaigns: many runs, declared in TOML, run on Dask, stored in Parquet, reported.

    spec      declare: the [campaign] product, validated before any run -> run specs
    runner    run: run_batch(specs), the same in this process and on a Dask worker
    store     keep: DIR/runs.parquet, parts written whole as batches finish
    engine    schedule: resume, batches by build, LocalCluster or --scheduler, retries
    report    measure: DIR/summary.md, summary.json, figures

``cogsym campaign FILE.toml --out DIR`` runs one (docs/guides/campaigns.md).
"""
