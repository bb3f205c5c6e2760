"""A run: its options (:mod:`~ehf.runs.options`), the pipeline from a record to estimates
and scores (:mod:`~ehf.runs.pipeline`) and the scores themselves (:mod:`~ehf.runs.metrics`)."""
