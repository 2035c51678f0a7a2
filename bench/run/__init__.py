"""Running a grid: config, recipes, jobs, executor (local or Dask), the CSV store, the runner."""
