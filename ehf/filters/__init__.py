"""The filters: their one table (:mod:`ehf.filters.registry`), the extended ladder driven
from Python (:mod:`ehf.filters.extended`, the reference engine) and compiled
(:mod:`ehf.filters.fast`), the UKF and the MEKF.

The reference engine's classes are here: ``ehf.filters.EKF``, ``EHF``, ``SOEHF`` and the
generic ``ExtendedFilter``."""

from ehf.filters.extended import (EHF, EKF, SOEHF, ExtendedFilter, FilterError, RunResult, run,
                                  step)

__all__ = ["EKF", "EHF", "SOEHF", "ExtendedFilter", "FilterError", "RunResult", "run", "step"]
