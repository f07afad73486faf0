"""Performance benchmark suite (issue 9): ``python -m bench.run`` / ``make bench``."""
