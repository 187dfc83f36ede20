"""Run-time plumbing: the persistent compile cache, memory readings, run records."""
