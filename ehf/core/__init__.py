"""The filter core: Eqs. 10-15 stated once (:mod:`~ehf.core.recursion`), their compiled
twins (:mod:`~ehf.core.kernel`) and the record loop (:mod:`~ehf.core.loop`)."""
