"""The models: the CBERS-2 satellite (:mod:`ehf.models.cbers2`) and the teaching models
(:mod:`ehf.models.examples`)."""
