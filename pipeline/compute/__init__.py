"""Computing a study: its plan (what is cached, what is left), the tasks that run on the workers
(`tasks`: plain functions of plain data) and their execution on Dask or in this process (`execute`)."""
