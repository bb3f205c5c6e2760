"""The filters of the workbook, one row each: the one table every layer reads.

A row says what a filter is called (its name on the command line and in every table, its
label in legends, its short name in panel notes), how it is drawn (colour and line
style, the same in every figure), what kind of filter it is and which engines run it. The
options (:mod:`ehf.runs.options`), the engine dispatch (:func:`ehf.runs.pipeline.run_arrays`), the
figures (:mod:`ehf.apps.plots`), the explorer, the ladder, the Monte Carlo, the campaign and
the command line's help all read it; none keeps a list of its own.

The ``family`` names the recursion that runs the filter:

* ``"extended"``: the ladder of Eqs. 10-15 (:mod:`ehf.core.recursion` and its compiled twin
  :mod:`ehf.core.kernel`), switched by the row's ``hinf``, ``second`` and ``posterior`` flags;
* ``"unscented"``: :mod:`ehf.filters.ukf`;
* ``"multiplicative"``: the quaternion EKF of :mod:`ehf.filters.mekf`.

Adding a filter of the extended family is one row here plus its equations in
:mod:`ehf.core.recursion` and :mod:`ehf.core.kernel` (``docs/architecture.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: The recursions a filter can belong to (module docstring).
FAMILIES = ("extended", "unscented", "multiplicative")
#: The engines: compiled with numba, or the numpy reference.
ENGINES = ("numba", "numpy")


@dataclass(frozen=True)
class Filter:
    """One filter of the workbook.

    Parameters
    ----------
    name : str
        Its name on the command line, in ``--filters``, in every table and file.
    label, short : str
        Its name in legends, and in panel notes where the legend has said what it is.
    color : str
        Its colour, the same in every figure.
    style : dict
        Its line style (matplotlib keywords: ``lw``, ``ls``, ``zorder``).
    family : {"extended", "unscented", "multiplicative"}
        The recursion that runs it (module docstring).
    hinf, second, posterior : bool
        Its rung of the extended family: an H-infinity filter (Eq. 15 checked, gamma > 0),
        with the second-order terms of Eqs. 11, 13 and 14, and with the a-posteriori gain
        ``P H^T (H P H^T + R)^-1``. All False for the Kalman filters.
    paper : bool
        One of the paper's three filters, which the main job runs unless told otherwise.
    engines : tuple of str
        The engines that run it.
    """

    name: str
    label: str
    short: str
    color: str
    style: dict = field(compare=False)
    family: str = "extended"
    hinf: bool = False
    second: bool = False
    posterior: bool = False
    paper: bool = False
    engines: tuple = ENGINES

    @property
    def rung(self):
        """The flags of its rung as :class:`ehf.core.recursion.Parameters` takes them."""
        return dict(hinf=self.hinf, second=self.second, posterior=self.posterior)

    @property
    def guaranteed(self):
        """The estimate whose error energy Eq. 6 bounds: ``"predicted"`` (``x_k`` before
        ``y_k``, :attr:`ehf.core.recursion.RunResult.x_prior`) or, for an a-posteriori filter,
        ``"filtered"`` (:attr:`~ehf.core.recursion.RunResult.x`); :mod:`ehf.studies.guarantee` says why.
        The Kalman filters' J is scored on the predicted one too, for comparison."""
        return "filtered" if self.posterior else "predicted"

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"filter {self.name!r}: family must be one of {FAMILIES}, "
                             f"got {self.family!r}")
        if (self.second or self.posterior) and not self.hinf:
            raise ValueError(f"filter {self.name!r}: second and posterior are H-infinity rungs "
                             f"(they need hinf)")
        if self.hinf and self.family != "extended":
            raise ValueError(f"filter {self.name!r}: only the extended family has "
                             f"H-infinity rungs")


#: Every filter, in the order of the command line's help and of the figures' legends.
#: Line styles: the EKF, the reference, on top and solid; the others under it, dashed and
#: dotted, so that a filter that coincides with another stays visible.
FILTERS = (
    Filter("ekf", "EKF", "EKF", "#1f77b4", dict(lw=1.4, ls="-", zorder=3), paper=True),
    Filter("ehf", "EHF (1st order)", "EHF", "#d62728", dict(lw=1.0, ls="--", zorder=2),
           hinf=True, paper=True),
    Filter("soehf", "SOEHF (2nd order)", "SOEHF", "#2ca02c", dict(lw=1.0, ls=":", zorder=2.5),
           hinf=True, second=True, paper=True),
    Filter("ukf", "UKF", "UKF", "#9467bd", dict(lw=1.0, ls="-.", zorder=2.2),
           family="unscented"),
    Filter("mekf", "MEKF (quaternion)", "MEKF", "#ff7f0e",
           dict(lw=1.2, ls=(0, (5, 1, 1, 1)), zorder=2.8), family="multiplicative"),
    Filter("aehf", "A-posteriori EHF", "AEHF", "#8c564b",
           dict(lw=1.0, ls=(0, (3, 1, 1, 1, 1, 1)), zorder=2.4), hinf=True, posterior=True),
)
#: The truth, drawn beside the filters in the figures.
TRUTH = dict(color="black", label="truth", style=dict(lw=1.0, ls="--", zorder=4))

NAMES = tuple(f.name for f in FILTERS)
#: The paper's three, which the main job and the Monte Carlo run unless told otherwise.
PAPER = tuple(f.name for f in FILTERS if f.paper)
#: The H-infinity filters (Eq. 15 and gamma apply to them).
HINF = tuple(f.name for f in FILTERS if f.hinf)
#: The ladder's order (notebook 5): the Kalman filters, then the H-infinity ones.
LADDER = tuple(f.name for f in FILTERS if not f.hinf) + HINF

_BY_NAME = {f.name: f for f in FILTERS}


def get(name):
    """The :class:`Filter` called ``name``, or a ValueError listing the names."""
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"filter must be one of {NAMES}, got {name!r}") from None


def check(filters):
    """``filters`` (a name or several) as a tuple of distinct names, or a ValueError."""
    if isinstance(filters, str):
        filters = (filters,)
    filters = tuple(filters)
    bad = [f for f in filters if f not in _BY_NAME]
    if bad or not filters:
        raise ValueError(f"filters must name some of {NAMES}, got {list(filters)}")
    repeated = sorted({f for f in filters if filters.count(f) > 1})
    if repeated:
        raise ValueError(f"filters named more than once: {repeated}")
    return filters


def is_hinf(name):
    """Whether ``name`` is an H-infinity filter (gamma and Eq. 15 apply)."""
    return get(name).hinf


def colors():
    """``name -> colour`` for every filter and ``"truth"``."""
    return {**{f.name: f.color for f in FILTERS}, "truth": TRUTH["color"]}


def labels():
    """``name -> label`` for every filter and ``"truth"``."""
    return {**{f.name: f.label for f in FILTERS}, "truth": TRUTH["label"]}


def short_names():
    """``name -> short name`` for every filter."""
    return {f.name: f.short for f in FILTERS}


def styles():
    """``name -> line style`` for every filter and ``"truth"``."""
    return {**{f.name: dict(f.style) for f in FILTERS}, "truth": dict(TRUTH["style"])}


def explorer_choices():
    """The explorer's menu of filter sets, ``label -> names``: the paper's three first
    (the default), then each filter beside the EKF, then each alone."""
    ekf = FILTERS[0]
    choices = {", ".join(_BY_NAME[n].short for n in PAPER[:-1]) + f" and {_BY_NAME[PAPER[-1]].short}":
               PAPER}
    for f in FILTERS[1:]:
        choices[f"{ekf.short} and {f.short}"] = (ekf.name, f.name)
    for f in FILTERS:
        choices[f.short] = (f.name,)
    return choices
