"""Runtime benchmarks for ``vitac bench`` (each module: ``run(options) -> BenchReport``)."""
