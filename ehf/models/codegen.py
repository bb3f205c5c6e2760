"""sympy expressions into plain-Python functions that fill a buffer: the code generator of
every model's generated module (:mod:`ehf.models.cbers2.derivation`,
:mod:`ehf.models.declare`).

Each generated function writes the non-zero entries of its result into ``out``, after
common-subexpression elimination, using ``math`` only, so that the same text runs in
Python and compiles with numba.
"""

from __future__ import annotations

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter


class Printer(PythonCodePrinter):
    """Plain-Python printer using ``math``; no numpy, so the output also compiles with numba."""

    def _print_Pi(self, expr):
        return "math.pi"


def function_source(name, args, unpack, entries, doc, returns=True):
    """Source of ``def name(args, out)`` that writes ``entries`` (index, expr) into ``out``,
    and returns it where ``returns`` (a function that returns nothing may be compiled
    without reference counting and still be called from code that counts them: a returned
    array would be released once too often there)."""
    printer = Printer({"fully_qualified_modules": True, "standard": "python3"})
    exprs = [e for _, e in entries]
    subexprs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"), optimizations="basic")
    lines = [f"def {name}({', '.join(args)}, out):", f'    """{doc}"""']
    lines += [f"    {u}" for u in unpack]
    lines += [f"    {s} = {printer.doprint(e)}" for s, e in subexprs]
    for (index, _), e in zip(entries, reduced):
        lines.append(f"    out[{', '.join(map(str, index))}] = {printer.doprint(e)}")
    if returns:
        lines.append("    return out")
    return "\n".join(lines)


def entries(obj):
    """Non-zero entries of a Matrix, or of a list of square matrices (a Hessian set)."""
    if isinstance(obj, list):
        return [((i, j, k), e) for i, m in enumerate(obj)
                for (j, k), e in zip(((j, k) for j in range(m.rows) for k in range(m.cols)), m)
                if e != 0]
    if obj.cols == 1:
        return [((i,), e) for i, e in enumerate(obj) if e != 0]
    return [((i, j), obj[i, j]) for i in range(obj.rows) for j in range(obj.cols)
            if obj[i, j] != 0]


def unpack(names, array):
    """``a, b, c = v[0], v[1], v[2]``: the line that names the entries of ``array``
    (an empty list for no names)."""
    if not names:
        return []
    return [f"{', '.join(names)} = {', '.join(f'{array}[{i}]' for i in range(len(names)))}"]
