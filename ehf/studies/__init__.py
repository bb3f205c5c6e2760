"""The studies: seeded Monte Carlo (:mod:`~ehf.studies.montecarlo`), campaigns on Dask and
their store, the ladder of notebook 5 and the linear lab of the H-infinity promise
(:mod:`~ehf.studies.guarantee`)."""
