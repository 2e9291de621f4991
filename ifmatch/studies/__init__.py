"""Studies built on the method: ablations, sweeps, training-set size, benches, the demo."""
