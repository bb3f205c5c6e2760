"""The statistics the studies share: the paired bootstrap of a ratio of scores."""

from __future__ import annotations

import numpy as np

#: Bootstrap resamples and the seed of their generator.
RESAMPLES, BOOT_SEED = 2000, 0


def paired_bootstrap(a, b, resamples=RESAMPLES, seed=BOOT_SEED, rng=None):
    """Median of the paired ratios ``a / b`` with its 95 % bootstrap interval.

    Parameters
    ----------
    a, b : array_like
        The same runs scored by two filters, in the same order (non-finite ratios, such as
        those of a missing run, are dropped).
    resamples, seed : int
        Bootstrap resamples and the seed of a fresh generator, unless ``rng`` is given (a
        caller bootstrapping several ratios in turn from one stream).

    Returns
    -------
    dict
        ``median, low, high, share_below_1, n``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ratio = a / b
    ratio = ratio[np.isfinite(ratio)]
    if ratio.size == 0:
        return dict(median=np.nan, low=np.nan, high=np.nan, share_below_1=np.nan, n=0)
    rng = np.random.default_rng(seed) if rng is None else rng
    boot = np.median(rng.choice(ratio, size=(resamples, ratio.size)), axis=1)
    return dict(median=float(np.median(ratio)), low=float(np.quantile(boot, 0.025)),
                high=float(np.quantile(boot, 0.975)), share_below_1=float(np.mean(ratio < 1)),
                n=int(ratio.size))
