"""ehf: extended and second-order extended H-infinity filters for CBERS-2 attitude estimation.

The layers, from the bottom up (``docs/layout.md``; ``docs/architecture.md``):

* ``ehf.core``: the filter core, Eqs. 10-15 stated once (``recursion``), their compiled
  twins (``kernel``) and the record loop (``loop``);
* ``ehf.filters``: the filters and their one table (``registry``): the extended ladder EKF,
  EHF, SOEHF and the a-posteriori EHF (``extended``, reference engine; ``fast``, compiled),
  the UKF and the MEKF;
* ``ehf.models``: the CBERS-2 model (vocabulary, sympy derivation and generated code,
  tuning, simulator) and the teaching models;
* ``ehf.data``: the record schema and strict loader;
* ``ehf.runs``: a run's options, the pipeline (``ehf.run``, ``ehf.compare``,
  ``ehf.gamma_limit``) and its scores;
* ``ehf.studies``: Monte Carlo, campaigns and their store, the ladder,
  the linear lab;
* ``ehf.apps``: the command line, outputs, figures, the explorer and the teaching helpers.
"""

from ehf.version import __version__

#: The modules of the flat layout before 0.2, by their new place: ``from ehf import
#: pipeline`` still works, with a DeprecationWarning, for one release.
_MOVED = {"recursion": "ehf.core.recursion", "kernel": "ehf.core.kernel",
          "fast": "ehf.filters.fast", "ukf": "ehf.filters.ukf",
          "mekf": "ehf.filters.mekf", "cbers2": "ehf.models.cbers2",
          "derivation": "ehf.models.cbers2.derivation", "tuning": "ehf.models.cbers2.tuning",
          "simulate": "ehf.models.cbers2.simulate", "examples": "ehf.models.examples",
          "options": "ehf.runs.options", "pipeline": "ehf.runs.pipeline",
          "metrics": "ehf.runs.metrics", "montecarlo": "ehf.studies.montecarlo",
          "campaign": "ehf.studies.campaign", "store": "ehf.studies.store",
          "ladder": "ehf.studies.ladder", "guarantee": "ehf.studies.guarantee",
          "cli": "ehf.apps.cli", "outputs": "ehf.apps.outputs", "plots": "ehf.apps.plots",
          "explorer": "ehf.apps.explorer", "served": "ehf.apps.served",
          "teaching": "ehf.apps.teaching"}


def __getattr__(name):
    # The public entry points, imported on first use so that ``import ehf`` stays light.
    import importlib
    if name in ("run", "compare", "gamma_limit"):
        return getattr(importlib.import_module("ehf.runs.pipeline"), name)
    if name == "Options":
        return importlib.import_module("ehf.runs.options").Options
    if name in ("core", "filters", "models", "data", "runs", "studies", "apps"):
        return importlib.import_module(f"ehf.{name}")      # ehf.data after a bare import ehf
    if name in _MOVED:
        import warnings
        warnings.warn(f"ehf.{name} has moved to {_MOVED[name]}", DeprecationWarning,
                      stacklevel=2)
        return importlib.import_module(_MOVED[name])
    raise AttributeError(f"module 'ehf' has no attribute {name!r}")
