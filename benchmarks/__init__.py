"""Benchmarks and reproduction scripts (not part of the test suite)."""
