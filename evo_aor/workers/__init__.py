"""Where episodes run: `pool` (the job a worker runs, the loky and Dask pools, their heartbeats and
restarts) and `dask_cluster` (a Dask scheduler, local or across machines)."""
