"""The paper lab: Table I, figures, scans, baselines (CSAS-like, TOPP-RA, slowdown), benchmarks."""
