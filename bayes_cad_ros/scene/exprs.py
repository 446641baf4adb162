"""A safe parser of affine expressions such as ``0.5*sx``, ``-pi/2``, ``q + 0.1``.

Scene files are untrusted: nothing is evaluated as Python.  The grammar is sums of
terms, products and quotients by numbers, parentheses, unary signs, numbers, ``pi``
and variable names; a product of two non-constant factors is refused (links and
entity dimensions are affine in the variables).
"""

import math
import re

from ..core.expressions import Expr

_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)|([A-Za-z_][A-Za-z0-9_.]*)|(\S))")
CONSTANTS = {"pi": math.pi}


class ExprSyntaxError(ValueError):
    """Not an affine expression; the message says why."""


def _tokens(text):
    pos, out = 0, []
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m:
            raise ExprSyntaxError(f"cannot read {text[pos:]!r}")
        num, name, op = m.groups()
        if num is not None:
            out.append(("num", float(num)))
        elif name is not None:
            out.append(("name", name))
        else:
            if op not in "+-*/()":
                raise ExprSyntaxError(f"unexpected character {op!r}")
            out.append(("op", op))
        pos = m.end()
    return out


def parse_expr(text):
    """Parse ``text`` into an :class:`Expr` (ExprSyntaxError when it is not affine)."""
    toks = _tokens(text)
    if not toks:
        raise ExprSyntaxError("empty expression")
    i = 0

    def peek():
        return toks[i] if i < len(toks) else (None, None)

    def take():
        nonlocal i
        i += 1
        return toks[i - 1]

    def expr():
        val = term()
        while peek() in (("op", "+"), ("op", "-")):
            op = take()[1]
            rhs = term()
            val = val + rhs if op == "+" else val - rhs
        return val

    def term():
        val = factor()
        while peek() in (("op", "*"), ("op", "/")):
            op = take()[1]
            rhs = factor()
            if op == "*":
                if not val.is_const and not rhs.is_const:
                    raise ExprSyntaxError("a product of two variables is not affine")
                val = val * rhs.const if rhs.is_const else rhs * val.const
            else:
                if not rhs.is_const:
                    raise ExprSyntaxError("division by a variable is not affine")
                if rhs.const == 0:
                    raise ExprSyntaxError("division by zero")
                val = val / rhs.const
        return val

    def factor():
        kind, v = peek()
        if kind == "op" and v in "+-":
            take()
            f = factor()
            return f if v == "+" else -f
        if kind == "op" and v == "(":
            take()
            e = expr()
            if peek() != ("op", ")"):
                raise ExprSyntaxError("missing ')'")
            take()
            return e
        if kind == "num":
            take()
            return Expr(v)
        if kind == "name":
            take()
            return Expr(CONSTANTS[v]) if v in CONSTANTS else Expr.of(v)
        raise ExprSyntaxError("expected a number, a name or '('" + (f", got {v!r}" if v else " at the end"))

    out = expr()
    if i != len(toks):
        raise ExprSyntaxError(f"unexpected {toks[i][1]!r}")
    return out
