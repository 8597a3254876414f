"""The benchmark: methods, the run configuration, the sweep, reports, statistics, claims, segcheck."""
