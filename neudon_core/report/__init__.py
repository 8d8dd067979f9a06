"""Human-facing outputs of the demo and benchmarks: mesh snapshots, markdown reports, machine info."""
