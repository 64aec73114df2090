"""Benchmark scripts (outside the runtime package): each prints its figures and regenerates its doc section."""
