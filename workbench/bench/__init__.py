"""Benchmarks and checks that print tables and write JSON: the paper's tables and the kernel timings."""
