"""The FIS's rule text: its syntax, its records (terms, ranges, rules), their parser and
the formatting that :meth:`FIS.to_text` and the FLL export share.
:class:`~torchfuzzy.FIS` (:mod:`torchfuzzy.fis`) is built from these records;
:mod:`torchfuzzy.fll` translates the same records to and from pyfuzzylite's FLL.

A rule base is text::

    # torchfuzzy FIS type=mamdani inputs=tip_angle,tip_radius outputs=command
    TERM tip_angle negative: sigmoid(a=-12, c=0)
    TERM tip_angle positive: sigmoid(a=12, c=0)
    TERM tip_radius near: sigmoid(a=-20, c=0.8)
    TERM tip_radius far: sigmoid(a=20, c=0.8)
    RANGE tip_radius: 0 3 clip     # inputs beyond the range are clipped to it
    RANGE command: -2 2
    TERM command minus: triangular(a=-2, b=-1, c=0)
    TERM command plus: triangular(a=0, b=1, c=2)
    R1: IF tip_angle IS negative AND tip_radius IS very near THEN command IS minus
    R2: IF tip_angle IS positive OR (tip_radius IS NOT near AND tip_angle IS NOT negative)
        THEN command IS plus WEIGHT 0.5

(a rule is one line; it is wrapped here to fit).

- ``TERM <variable> <name>: <mf>(param=value, …)`` defines a linguistic term with any
  membership function of :data:`torchfuzzy.membership.MEMBERSHIPS`; the parameters may
  also be given in order (``triangular(0, 5, 10)``).  Feet and shoulders may be infinite
  (``trapezoidal(a=5, b=10, c=inf, d=inf)`` is a right shoulder); parameters out of order
  (``triangular(5, 0, 0)``) or a zero width are refused.  Output terms of a Sugeno system
  are a constant or a linear equation of the inputs instead: ``TERM command minus: -1``,
  ``TERM speed fast: 0.5*tip_radius - 0.25*tip_angle + 1`` (``2*x+1``, ``x + 1``, ``-x``).
- ``RANGE <variable>: low high [clip|pass]`` declares a variable's universe.  A Mamdani
  output needs one (it is defuzzified on ``resolution`` points of it).  An input outside its
  range is clipped to it with ``clip`` (scikit-fuzzy's behaviour, pyfuzzylite's
  ``lock-range``) or passed through as it is with ``pass`` (the default, and what an input
  without a RANGE gets); a Sugeno output with ``clip`` is clipped to its range.
- A rule (the name before ``:`` is optional) is ``IF <antecedent> THEN <consequents>``.  The
  antecedent joins clauses ``<input> IS [hedge …] <term>`` with ``AND`` (the T-norm) and
  ``OR`` (the S-norm), ``AND`` binding tighter, and parentheses.  The hedges are
  :data:`~torchfuzzy.membership.HEDGES` (``not``, ``very``, ``somewhat``, ``extremely``,
  ``seldom``: pyfuzzylite's set), applied from the term outwards.  The consequents
  ``<output> IS [hedge …] <term>`` are separated by commas (or ``AND``); a Mamdani consequent
  may carry hedges, a Sugeno one may not.  An optional ``WEIGHT w`` (or ``WITH w``, as in
  pyfuzzylite) in ``[0, 1]`` ends the rule and scales its firing strength, in both kinds.
- Keywords (``TERM``, ``RANGE``, ``IF``, ``IS``, ``AND``, ``OR``, ``THEN``, ``WEIGHT``,
  ``WITH``, ``clip``, ``pass``) and hedges are case-insensitive; variable and term names are
  not.  ``#`` starts a comment that runs to the end of the line.
- Header settings (``key=value`` on the ``# torchfuzzy FIS`` line): ``type``
  (``mamdani``/``sugeno``), ``and`` (a T-norm of :data:`~torchfuzzy.membership.T_NORMS`,
  default ``min``), ``or`` (an S-norm of :data:`~torchfuzzy.membership.S_NORMS`, default
  ``max``), ``implication`` (a T-norm, default ``min``), ``aggregation`` (an S-norm, default
  ``max``; ``bounded_sum`` is ``min(1, Σ)``, ``unbounded_sum`` is ``Σ``), ``defuzzification``
  (Mamdani: ``centroid``, ``bisector``, ``mom``, ``som``, ``lom``; Sugeno: ``wtaver``,
  ``wtsum``), ``resolution`` (points of a Mamdani output's universe, default 1001),
  ``integration`` (``trapezoid``: ``resolution`` points from end to end, the end points
  weighing half, so that a piecewise-linear set's centroid is exact to ``O(h²)``; or
  ``midpoint``: the midpoints of ``resolution`` equal intervals, pyfuzzylite's rule), and
  ``default`` (a number or ``nan``): the output where no rule fires (default ``nan``,
  pyfuzzylite's convention; a forward in which it happens warns once per system).

Errors in the text raise :class:`~torchfuzzy.rules.RuleSyntaxError` with the line, the column
and the offending token.  :meth:`FIS.to_text` writes a system back in this syntax;
:meth:`FIS.to_fll` and :meth:`FIS.from_fll` translate pyfuzzylite's FLL format.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from torchfuzzy.membership import HEDGES
from torchfuzzy.rules import (
    Line,
    RuleSyntaxError,
    header_settings,
    parse_linear,
    parse_membership,
)

MAMDANI_DEFUZZ = ("centroid", "bisector", "mom", "som", "lom")
SUGENO_DEFUZZ = ("wtaver", "wtsum")
INTEGRATIONS = ("trapezoid", "midpoint")
SETTINGS = (
    "type",
    "inputs",
    "outputs",
    "and",
    "or",
    "implication",
    "aggregation",
    "defuzzification",
    "resolution",
    "integration",
    "default",
)
KEYWORDS = {"IF", "IS", "AND", "OR", "THEN", "WEIGHT", "WITH"}
#: the deepest nesting of parentheses a rule may have
MAX_NESTING = 32


@dataclass
class Term:
    variable: str
    name: str
    mf: str | None  # a membership function name, or None for a Sugeno linear output
    params: dict[str, float] = field(default_factory=dict)
    constant: float = 0.0
    coefficients: dict[str, float] = field(default_factory=dict)


@dataclass
class Range:
    """A variable's universe ``[low, high]``; ``clip``: values outside are clipped to it."""

    low: float
    high: float
    clip: bool = False


@dataclass
class Clause:
    """``variable IS [hedges…] term``; ``hedges`` as written (the last applies first)."""

    variable: str
    term: str
    hedges: tuple[str, ...] = ()


@dataclass
class Connective:
    """``operands`` joined by ``operator`` (``"AND"``: the T-norm, ``"OR"``: the S-norm)."""

    operator: str
    operands: list[Clause | Connective]


@dataclass
class FuzzyRule:
    name: str
    antecedent: Clause | Connective
    consequents: list[Clause]
    weight: float = 1.0

    def clauses(self) -> list[Clause]:
        """The antecedent's clauses, left to right."""
        found, stack = [], [self.antecedent]
        while stack:
            node = stack.pop()
            if isinstance(node, Clause):
                found.append(node)
            else:
                stack.extend(reversed(node.operands))
        return found


@dataclass
class FISDefinition:
    """Everything a :class:`~torchfuzzy.FIS` is built from, as the rule-text and FLL parsers
    read it: ``FIS(d.inputs, d.outputs, d.terms, d.rules, d.ranges, **d.options)``.
    ``options`` are the constructor's keyword settings, already typed (``resolution`` an
    ``int``, ``default`` a ``float``)."""

    inputs: list[str]
    outputs: list[str]
    terms: list[Term]
    rules: list[FuzzyRule]
    ranges: dict[str, Range]
    options: dict[str, Any]


# header key -> the FIS constructor's keyword
_OPTION_NAMES = {
    "type": "type",
    "and": "conjunction",
    "or": "disjunction",
    "implication": "implication",
    "aggregation": "aggregation",
    "defuzzification": "defuzzification",
    "integration": "integration",
}


def header_options(settings: dict[str, str]) -> dict[str, Any]:
    """A header's ``key=value`` settings (``inputs`` and ``outputs`` aside) as the
    :class:`~torchfuzzy.FIS` constructor's typed keyword arguments; names are lower-cased,
    ``resolution`` read as an integer and ``default`` as a number (or ``nan``)."""
    options: dict[str, Any] = {}
    for key, value in settings.items():
        if key in _OPTION_NAMES:
            options[_OPTION_NAMES[key]] = value.lower()
        elif key == "resolution":
            try:
                options["resolution"] = int(value)
            except ValueError:
                raise ValueError(f"resolution= must be an integer, got {value!r}") from None
        elif key == "default":
            try:
                options["default"] = float(value)
            except ValueError:
                raise ValueError(f"default= must be a number or nan, got {value!r}") from None
        elif key not in ("inputs", "outputs"):
            raise ValueError(f"unknown setting {key!r}; known: {', '.join(SETTINGS)}")
    return options


def fis_definition(
    settings: dict[str, str], terms: list[Term], ranges: dict[str, Range], rules: list[FuzzyRule]
) -> FISDefinition:
    """The definition a parser hands over, from its header settings and records."""
    inputs, outputs = settings["inputs"].split(","), settings["outputs"].split(",")
    return FISDefinition(inputs, outputs, terms, rules, ranges, header_options(settings))


# --------------------------------------------------------------------------- the parser
# the tokens are the library's one rule language (torchfuzzy.rules); the grammar here adds
# what a hand-written rule base needs: TERM and RANGE lines, OR, hedges, parentheses


def parse_fis_text(text: str) -> FISDefinition:
    """Parse rule-base text into the definition of a :class:`~torchfuzzy.FIS`."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    settings: dict[str, str] | None = None
    terms: list[Term] = []
    ranges: dict[str, Range] = {}
    rules: list[FuzzyRule] = []
    inputs: list[str] = []
    outputs: list[str] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        if raw.lstrip().startswith("#"):
            if settings is None and (header := header_settings(raw, line_no, "FIS")):
                settings = _check_header(raw, line_no, header[1])
                inputs, outputs = settings["inputs"].split(","), settings["outputs"].split(",")
            continue
        body = raw.split("#", 1)[0].rstrip()
        if not body.strip():
            continue
        if settings is None:
            raise RuleSyntaxError(
                "expected the '# torchfuzzy FIS inputs=… outputs=…' header first", line_no, 0, raw
            )
        line = Line(body, line_no)
        if line.at("TERM"):
            line.take("TERM")
            variable = line.name("variable", inputs + outputs)
            column = line.column()
            name = line.name("term name")
            if line.take("':' after the term name") != ":":
                line.pos -= 1
                raise line.error("expected ':' after the term name")
            if any(t.variable == variable and t.name == name for t in terms):
                raise line.error(f"term {name!r} of {variable} defined twice", column)
            terms.append(_parse_term(line, variable, name, variable in outputs, inputs))
        elif line.at("RANGE"):
            line.take("RANGE")
            variable = line.name("variable", inputs + outputs)
            if line.peek() == ":":
                line.take(":")
            column = line.column()
            low = line.number("the range's low end")
            high = line.number("the range's high end")
            if not low < high:
                raise line.error("RANGE needs low < high", column)
            clip = False
            if line.peek() is not None:
                policy = line.name("a policy (clip or pass)", None).lower()
                if policy not in ("clip", "pass"):
                    line.pos -= 1
                    raise line.error("a range's policy is clip or pass")
                clip = policy == "clip"
            line.end("the range")
            if variable in ranges:
                raise line.error(f"{variable} has two RANGE lines", 0)
            ranges[variable] = Range(low, high, clip)
        else:
            rules.append(parse_rule(line, len(rules) + 1, inputs, outputs, terms))
    if settings is None:
        raise ValueError("rule text has no '# torchfuzzy FIS inputs=… outputs=…' header line")
    if not rules:
        raise ValueError("rule text holds no rules")
    return fis_definition(settings, terms, ranges, rules)


def is_variable_name(name: str) -> bool:
    """Can ``name`` name a variable: an identifier that is not a keyword?"""
    return bool(re.fullmatch(r"[A-Za-z_]\w*", name)) and name.upper() not in KEYWORDS


def _check_header(raw: str, line_no: int, settings: dict[str, str]) -> dict[str, str]:
    """A FIS header's settings: known keys, inputs and outputs named as identifiers."""
    for key, value in settings.items():
        if key not in SETTINGS:
            raise RuleSyntaxError(
                f"unknown setting {key!r}; known: {', '.join(SETTINGS)}",
                line_no,
                raw.find(f"{key}={value}"),
                raw,
            )
    for key in ("inputs", "outputs"):
        if key not in settings:
            raise RuleSyntaxError(f"header must give {key}=…", line_no, 0, raw)
    names = settings["inputs"].split(",") + settings["outputs"].split(",")
    for name in names:
        if not is_variable_name(name):
            raise RuleSyntaxError(
                f"variable name {name!r} must be an identifier and not a keyword",
                line_no,
                raw.find(name),
                raw,
            )
    if len(set(names)) != len(names):
        raise RuleSyntaxError("a variable is named twice in inputs/outputs", line_no, 0, raw)
    return settings


def _parse_term(line: Line, variable: str, name: str, is_output: bool, inputs) -> Term:
    column = line.column()
    if line.peek_kind() == "name" and line.peek(1) == "(":
        mf, params = parse_membership(line, finite=False, known_only=True)
        line.end("the term")
        return Term(variable, name, mf, params)
    if not is_output:
        raise line.error("expected 'mf(param=value, …)'", column)
    expected = "expected 'mf(…)', a number or a linear equation such as '0.5*x - 0.25*y + 1'"
    constant, coefficients = parse_linear(line, inputs, expected)
    if line.peek() is not None:
        raise line.error("expected '+' or '-' between the terms of a linear output")
    return Term(variable, name, None, {}, constant, coefficients)


def parse_rule(
    line: Line, number: int, inputs: list[str], outputs: list[str], terms: list[Term]
) -> FuzzyRule:
    name = f"R{number}"
    if line.peek_kind() == "name" and line.peek(1) == ":" and not line.at("IF"):
        name = line.take("rule name")
        line.take(":")
    line.expect("IF")
    defined = {(t.variable, t.name) for t in terms}

    def clause(variables: list[str], kind: str) -> Clause:
        variable = line.name(kind, variables)
        line.expect("IS")
        hedges = []
        while (
            (line.peek() or "").lower() in HEDGES
            and line.peek_kind(1) == "name"
            and line.peek(1).upper() not in KEYWORDS
        ):
            hedges.append(line.take("hedge").lower())
        if line.peek_kind() != "name":
            raise line.error("expected a term")
        term = line.take("term")
        if (variable, term) not in defined:
            line.pos -= 1
            known = ", ".join(sorted(t for v, t in defined if v == variable)) or "none"
            raise line.error(f"{variable} has no term {term!r}; known: {known}")
        return Clause(variable, term, tuple(hedges))

    def joined(operator: str, operand: Callable[[], Clause | Connective]):
        """``operand (operator operand)*``: one operand, or their Connective."""
        operands = [operand()]
        while line.at(operator):
            line.take(operator)
            operands.append(operand())
        return operands[0] if len(operands) == 1 else Connective(operator, operands)

    def expression() -> Clause | Connective:  # an OR of ANDs: AND binds tighter
        return joined("OR", lambda: joined("AND", atom))

    depth = 0

    def atom() -> Clause | Connective:
        nonlocal depth
        if line.peek() == "(":
            if depth == MAX_NESTING:  # the parser, the evaluation and the writer recurse
                raise line.error(f"parentheses nested deeper than {MAX_NESTING}")
            line.take("(")
            depth += 1
            inner = expression()
            depth -= 1
            if line.peek() != ")":
                raise line.error("expected ')'")
            line.take(")")
            return inner
        return clause(inputs, "input")

    antecedent = expression()
    line.expect("THEN")
    consequents = [clause(outputs, "output")]
    while line.peek() == "," or line.at("AND"):
        line.take("separator")
        consequents.append(clause(outputs, "output"))
    if len({c.variable for c in consequents}) != len(consequents):
        raise line.error("an output is concluded twice in one rule", 0)
    weight = 1.0
    if line.at("WEIGHT") or line.at("WITH"):
        line.take("WEIGHT")
        column = line.column()
        weight = line.number("the weight")
        if not 0 <= weight <= 1:
            raise line.error("WEIGHT must lie in [0, 1]", column)
    line.end("the rule")
    return FuzzyRule(name, antecedent, consequents, weight)


# --------------------------------------------------------------------------- writing
def format_number(value: float, digits: int | None = None) -> str:
    """``value`` with ``digits`` significant digits (``None``: Python's round-trip ``repr``);
    ``inf``, ``-inf`` and ``nan`` by name."""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}" if digits else repr(float(value))


def format_expression(node: Clause | Connective, nested: bool = False, lower: bool = False) -> str:
    """An antecedent as rule text; nested connectives are parenthesised; ``lower``: the
    keywords in lower case (FLL's)."""
    keyword = str.lower if lower else str.upper
    if isinstance(node, Clause):
        return f"{node.variable} {keyword('IS')} {' '.join([*node.hedges, node.term])}"
    inner = f" {keyword(node.operator)} ".join(
        format_expression(o, nested=True, lower=lower) for o in node.operands
    )
    return f"({inner})" if nested else inner


def format_linear(constant: float, coefficients: dict[str, float], digits=None) -> str:
    parts = [f"{format_number(c, digits)}*{name}" for name, c in coefficients.items() if c]
    text = " + ".join([*parts, format_number(constant, digits)])
    return text.replace("+ -", "- ")
