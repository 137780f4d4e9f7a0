"""Benchmarks behind ``rwp-twin bench``: medians of repeated runs and ratios against a
baseline measured in the same run. Figures only; no timing assertion anywhere."""
