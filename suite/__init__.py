"""obsbench engine: registries, linearization checks, grids, norms, Taylor arithmetic, CLI."""
