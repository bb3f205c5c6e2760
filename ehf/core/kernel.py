"""The compiled engine's half of :mod:`ehf.core.recursion`: it hands that module's functions
to numba.

:mod:`ehf.core.recursion` states Eqs. 10-15 in numpy, and beside each statement its compiled
twin (marked :func:`ehf.core.recursion.compiled`, named ``<statement>_into`` where the names
would clash): the same equation as loops into buffers made once per record, all in one
record (:func:`ehf.core.recursion.workspace`, passed as one pointer). Compiled as it
stands, the numpy form allocates a small array for nearly every product and hands each
``@`` to BLAS, whose call costs more than a 6x6 product: about 5 us per EKF step here.
``tests/test_twins.py`` holds each twin equal to its statement on random inputs,
``tests/test_kernel.py`` whole steps (:func:`ehf.core.recursion.step_into` against
:func:`ehf.core.recursion.step`), and ``tests/test_fast.py`` whole runs. Some things are
computed another way, to the same values (to rounding):

* Eq. 15's smallest eigenvalue, which :func:`ehf.core.recursion.smallest_eigenvalue` finds
  without solving an eigenvalue problem (LAPACK's call through numba costs more than the
  rest of the step);
* the EKF's ``K y~`` and ``P M^-1`` (gamma = 0), by the matrix inversion lemma
  (:func:`ehf.core.recursion.covariance_form`): one q x q factor instead of two 6 x 6 ones,
  and substitutions instead of its inverse; its test of P by the pivots of ``L D L^T``
  (:func:`ehf.core.recursion.positive_definite`), the factor being unused;
* the H-infinity rungs' inverses of P, of Eq. 15's matrix, of A and of Eq. 13's matrix by
  symmetric sweeps (:func:`ehf.core.recursion.sweep_inverse_into`), whose pivots give the
  factor's verdict too;
* Eq. 13's ``M_k lam_k`` from products with vectors (:func:`ehf.core.recursion.multiplier_into`),
  never forming ``M_k``; Eq. 11's second-order terms over the Hessians' structural
  non-zeros only (:func:`ehf.core.recursion.trace_terms_into`);
* the H-infinity rungs factor ``A_k`` only where the factor is used or a failure must be
  named (:func:`ehf.core.recursion.step_into`).

This module is imported by the compiled engine only (:mod:`ehf.filters.fast`, and the
compiled UKF and MEKF through it), so that ``--engine numpy`` never imports numba.
"""

from __future__ import annotations

import importlib.util
import sys
import threading

from numba.core import cgutils, types
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic, overload, register_jitable
from numba.np.arrayobj import make_array, populate_array

from ehf.core import recursion

#: How the twins are compiled: without numba's reference counting (``_nrt=False``), except
#: the few marked ``counts`` (they allocate). They only index buffers made by
#: :func:`ehf.core.recursion.workspace` and the caller, so they need none, and the counting
#: cost more than the arithmetic: an atomic increment and decrement for every array a
#: function touches, half of an EKF step here (1.7 us with it, 0.85 us without). Such a
#: function must not return an array to a caller that counts references (that caller
#: would release a reference it was never given); none of the twins returns one.
JITABLE = dict(nogil=True, _nrt=False)
#: ``numba.extending.register_jitable`` with :data:`JITABLE`: how the generated model and
#: the engine's own loop helpers are compiled too (:mod:`ehf.filters.fast`).
_REGISTERED = set()
_LOCK = threading.RLock()     # the filters of one compare compile from their threads


def jitable(fn, **options):
    """``numba.extending.register_jitable`` with :data:`JITABLE` (or ``options``), once per
    function: the compiled loops of several models share the helpers they bind in."""
    with _LOCK:
        if fn not in _REGISTERED:
            register_jitable(**(options or JITABLE))(fn)
            _REGISTERED.add(fn)
    return fn


def register(rec):
    """Hand the compiled twins of ``rec`` (:mod:`ehf.core.recursion`, or a copy of it at other
    sizes, :func:`sized`) to numba."""
    @overload(rec.cholesky, jit_options={"nogil": True})
    def _cholesky_loops(a):
        """Compiled :func:`ehf.core.recursion.cholesky`: :func:`ehf.core.recursion.cholesky_by_loops`."""
        return rec.cholesky_by_loops

    @overload(rec.tril_inverse, jit_options={"nogil": True})
    def _tril_inverse_loops(L):
        """Compiled :func:`ehf.core.recursion.tril_inverse`: :func:`ehf.core.recursion.tril_inverse_by_loops`."""
        return rec.tril_inverse_by_loops

    # The numpy statements that compiled code calls as they stand (the policy and gate
    # rules; the compiled UKF and MEKF call more), with reference counting, since they
    # allocate; the Cholesky factor and triangular inverse through the loops above, whose
    # LAPACK calls through numba cost more than the loops at this size.
    for fn in rec.KERNELS:
        if fn not in (rec.cholesky, rec.tril_inverse):
            register_jitable(nogil=True)(fn)
    # The twins.
    for fn, counts in rec.COMPILED:
        register_jitable(**dict(JITABLE, _nrt=counts))(fn)


@intrinsic
def _view2d(typingctx, buf, a, b):
    """A C-contiguous (a, b) view of the leading ``a b`` entries of the contiguous 1-D ``buf``:
    the array header only (``buf[:a * b].reshape((a, b))`` calls numba's C helper for a
    general reshape, 14 ns against 1 here)."""
    if not (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"):
        return None
    rettype = types.Array(buf.dtype, 2, "C")

    def codegen(context, builder, signature, args):
        src = make_array(signature.args[0])(context, builder, args[0])
        out = make_array(rettype)(context, builder)
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(
            context.get_data_type(buf.dtype)))
        rows = context.cast(builder, args[1], signature.args[1], types.intp)
        cols = context.cast(builder, args[2], signature.args[2], types.intp)
        populate_array(out, data=src.data, shape=cgutils.pack_array(builder, [rows, cols]),
                       strides=cgutils.pack_array(builder, [builder.mul(cols, itemsize),
                                                            itemsize]),
                       itemsize=itemsize, meminfo=src.meminfo, parent=src.parent)
        return impl_ret_borrowed(context, builder, rettype, out._getvalue())

    return rettype(buf, a, b), codegen


def view(fn):
    """Compile ``fn(buf, a, b)``, whose Python body is ``buf[:a * b].reshape((a, b))``, as
    :func:`_view2d` (the compiled UKF's products take such views of its flat buffers)."""
    with _LOCK:
        if fn not in _REGISTERED:
            overload(fn, jit_options=dict(nogil=True))(lambda buf, a, b: (
                lambda buf, a, b: _view2d(buf, a, b)))
            _REGISTERED.add(fn)
    return fn


register(recursion)
N_X, N_Y = recursion.N_X, recursion.N_Y
_SIZED = {(N_X, N_Y): recursion}


def sized(n, m):
    """:mod:`ehf.core.recursion` with its twins compiled for ``n`` states and ``m``
    measurements: a module of its own, loaded from the same file, whose loops run over
    those sizes (:data:`ehf.core.recursion.N_X` says why sizes known when compiled pay).

    Its Python-level names (``FilterError``, ``RunResult``, ...) are copies: only compiled
    code uses the module, and the engine reports failures through :mod:`ehf.core.recursion`
    itself.
    """
    key = (int(n), int(m))
    with _LOCK:                     # the filters of one compare ask from their threads
        return _sized(key)


def _sized(key):
    if key not in _SIZED:
        name = f"ehf.core._recursion_{key[0]}x{key[1]}"
        spec = importlib.util.spec_from_file_location(name, recursion.__file__)
        rec = importlib.util.module_from_spec(spec)
        sys.modules[name] = rec
        spec.loader.exec_module(rec)
        rec.N_X, rec.N_Y = key       # read by numba when the twins are compiled
        register(rec)
        _SIZED[key] = rec
    return _SIZED[key]
