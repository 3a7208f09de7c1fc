"""A campaign directory's files, by name: what the engine, the store, the report and the command line
all read and write (``DIR/`` the ``--out`` directory, ``BUILDS/`` the build directory)."""

#: DIR/: the campaign's record (its identity, base parameters and sessions)
RECORD = "campaign.json"
#: DIR/: the lock file of the campaign process writing into the directory
LOCK = ".campaign.lock"
#: DIR/: the dataset of the runs' rows (Parquet parts)
RUNS = "runs.parquet"
#: DIR/runs.parquet/: where a part that is damaged or of another campaign is moved
QUARANTINE = "quarantine"
#: BUILDS/: the time per run of each build (cogsym.campaign.engine.read_run_times)
RUN_TIMES = "campaign-run-times.json"
