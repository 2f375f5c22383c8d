"""Speed benchmarks (``make bench``): never run by the test suite, never gate CI on a wall-clock number."""
