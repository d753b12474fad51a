"""Console entry points: thin Hydra wrappers that turn configs into typed objects."""
