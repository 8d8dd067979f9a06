"""Human-facing outputs of the demo and benchmarks: mesh snapshots and markdown reports."""
