"""A safe parser of affine expressions such as ``0.5*sx``, ``-pi/2``, ``q + 0.1``.

Scene files are untrusted: nothing is evaluated as Python.  The grammar is sums of
terms, products and quotients by numbers, parentheses, unary signs, numbers, ``pi``
and variable names; a product of two non-constant factors is refused (links and
entity dimensions are affine in the variables).  The text is bounded (:data:`MAX_LENGTH`
characters, :data:`MAX_DEPTH` nested parentheses or signs) and every number and
intermediate result must be finite, so ``'1e999'`` or ``'1e308*10*sx'`` is an error here
rather than an infinity that reaches the solver.
"""

import math
import re
from typing import cast

from ..core.expressions import Expr

_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)|([A-Za-z_][A-Za-z0-9_.]*)|(\S))")
CONSTANTS = {"pi": math.pi}
MAX_LENGTH = 10_000        # characters of one expression
MAX_DEPTH = 50             # nested parentheses and unary signs


class ExprSyntaxError(ValueError):
    """Not an affine expression; the message says why."""


def constant(e: Expr) -> float:
    """Return the constant term of an expression."""
    return float(e.const)


# ("num", 1.5), ("name", "sx"), ("op", "+"); (None, None) past the end
Token = tuple[str | None, float | str | None]


def _finite(e: Expr, what: str) -> Expr:
    """Return ``e`` when its constant and coefficients are finite numbers."""
    values = [constant(e), *e.coefs.values()]
    if not all(math.isfinite(v) for v in values):
        raise ExprSyntaxError(f"{what} is not a finite number (it overflows)")
    return e


def _tokens(text: str) -> list[Token]:
    if len(text) > MAX_LENGTH:
        raise ExprSyntaxError(f"longer than {MAX_LENGTH} characters")
    pos = 0
    out: list[Token] = []
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m:
            raise ExprSyntaxError(f"cannot read {text[pos:]!r}")
        num, name, op = m.groups()
        if num is not None:
            if not math.isfinite(float(num)):
                raise ExprSyntaxError(f"the number {num} is not finite (it overflows)")
            out.append(("num", float(num)))
        elif name is not None:
            out.append(("name", name))
        else:
            if op not in "+-*/()":
                raise ExprSyntaxError(f"unexpected character {op!r}")
            out.append(("op", op))
        pos = m.end()
    return out


class _Parser:
    """Recursive descent over the tokens: expr = term {+- term}; term = factor {*/ factor}."""

    def __init__(self, toks: list[Token]) -> None:
        self.toks = toks
        self.i = 0
        self.depth = 0

    def peek(self) -> Token:
        return self.toks[self.i] if self.i < len(self.toks) else (None, None)

    def take(self) -> Token:
        self.i += 1
        return self.toks[self.i - 1]

    def expr(self) -> Expr:
        val = self.term()
        while self.peek() in (("op", "+"), ("op", "-")):
            op = self.take()[1]
            rhs = self.term()
            val = _finite(val + rhs if op == "+" else val - rhs, "a sum")
        return val

    def term(self) -> Expr:
        val = self.factor()
        while self.peek() in (("op", "*"), ("op", "/")):
            op = self.take()[1]
            rhs = self.factor()
            if op == "*":
                if not val.is_const and not rhs.is_const:
                    raise ExprSyntaxError("a product of two variables is not affine")
                val = _finite(val * constant(rhs) if rhs.is_const else rhs * constant(val), "a product")
            else:
                if not rhs.is_const:
                    raise ExprSyntaxError("division by a variable is not affine")
                if constant(rhs) == 0:
                    raise ExprSyntaxError("division by zero")
                val = _finite(val / constant(rhs), "a quotient")
        return val

    def factor(self) -> Expr:
        kind, v = self.peek()
        if kind == "op" and v in ("+", "-", "("):
            self.depth += 1
            if self.depth > MAX_DEPTH:
                raise ExprSyntaxError(f"nested deeper than {MAX_DEPTH} levels of parentheses or signs")
            self.take()
            if v == "(":
                e = self.expr()
                if self.peek() != ("op", ")"):
                    raise ExprSyntaxError("missing ')'")
                self.take()
            else:
                e = self.factor() if v == "+" else -self.factor()
            self.depth -= 1
            return e
        if kind == "num":
            self.take()
            return Expr(cast(float, v))             # a "num" token holds a float
        if kind == "name":
            self.take()
            return Expr(CONSTANTS[str(v)]) if v in CONSTANTS else Expr.of(cast(str, v))
        raise ExprSyntaxError("expected a number, a name or '('" + (f", got {v!r}" if v else " at the end"))


def parse_expr(text: str) -> Expr:
    """Parse ``text`` into an affine :class:`~bayes_cad_ros.core.expressions.Expr`.

    Parameters
    ----------
    text : str
        Sums of terms, products and quotients by numbers, parentheses, unary signs,
        numbers, ``pi`` and variable names.

    Returns
    -------
    Expr

    Raises
    ------
    ExprSyntaxError
        When the text is not an affine expression, saying why.
    """
    toks = _tokens(text)
    if not toks:
        raise ExprSyntaxError("empty expression")
    p = _Parser(toks)
    out = p.expr()
    if p.i != len(toks):
        raise ExprSyntaxError(f"unexpected {toks[p.i][1]!r}")
    return out
