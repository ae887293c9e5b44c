"""A run on disk: its directory (`rundir`: config, programs, frames, log, lock), its SQLite store
(`store`: the schema, and every read and write of it) and the tables notebooks read (`results.load`)."""
