"""Rules a person can read, and back: the library's one rule language.

Interpretable modules turn their parameters into :class:`Rule` objects and print them as::

    # torchfuzzy GaussianFFN inputs=q1,q2 outputs=dq1,dq2
    R1: IF q1 is about 0.42 (±0.13) AND q2 is about -1.2 (±0.5) THEN dq1 = 0.031, dq2 = -0.004

The first line names the model kind and the settings needed to rebuild it; :func:`from_rules_text`
parses the text back into an equivalent module (of torch's default dtype unless ``dtype=``
says otherwise).  An antecedent term is either ``about C (±W)`` (``+-`` reads the same; a
Gaussian-type term whose exact form the model kind defines) or an explicit membership function
such as ``bell(a=0.18, b=2.05, c=0.48)``; either may carry a linguistic label (``q1 is low
about 0.42 (±0.13)``).  Where rules share their terms (ANFIS's grid) each term is written once,
``TERM x1 low: bell(a=…, b=…, c=…)``, and the rules name it: ``IF x1 is low AND …``.  By
default numbers are printed with enough digits to round-trip the module's dtype exactly;
``precision=k`` prints ``k`` decimals for reading.

The same tokens and keywords (``IF``, ``IS``, ``AND``, ``THEN``, ``TERM``, in either case;
``#`` comments) are the grammar of a hand-written :class:`~torchfuzzy.FIS`
(:mod:`torchfuzzy.fis`), which adds ``OR``, hedges, parentheses and ``RANGE`` lines:
:func:`from_rules_text` reads a ``# torchfuzzy FIS`` rule base too, and
:meth:`FIS.from_text <torchfuzzy.FIS.from_text>` reads the text of the models that are Sugeno
systems (GaussianFFN, ANFIS).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchfuzzy.membership import MEMBERSHIPS, check_params

LABEL_SETS: dict[int, tuple[str, ...]] = {
    2: ("low", "high"),
    3: ("low", "medium", "high"),
    4: ("very_low", "low", "high", "very_high"),
    5: ("very_low", "low", "medium", "high", "very_high"),
    7: ("extremely_low", "very_low", "low", "medium", "high", "very_high", "extremely_high"),
}


@dataclass
class Antecedent:
    """One ``input is [label] term`` clause.

    ``mf == "about"`` means the model's own Gaussian-type term with ``params = {"c", "w"}``;
    otherwise ``mf`` names an entry of :data:`torchfuzzy.membership.MEMBERSHIPS`.
    """

    input: str
    mf: str
    params: dict[str, float]
    label: str | None = None


@dataclass
class Rule:
    """``IF antecedents THEN consequents``; a consequent maps an output name to its constant and,
    for first-order (TSK) rules, to coefficients of the inputs."""

    name: str
    antecedents: list[Antecedent]
    consequents: dict[str, float]
    coefficients: dict[str, dict[str, float]] = field(default_factory=dict)
    attributes: dict[str, float | bool] = field(default_factory=dict)  # e.g. count, fixed
    firing: float | None = None  # mean normalised firing strength on data, when measured


def _fmt(value: float, digits: int | None, precision: int | None) -> str:
    if precision is not None:
        return f"{value:.{precision}f}"
    return f"{value:.{digits}g}" if digits else repr(float(value))


def round_trip_digits(dtype: torch.dtype) -> int | None:
    """Significant digits that reproduce every value of ``dtype`` exactly (None: Python's
    shortest round-trip ``repr`` of a float64)."""
    return {torch.float16: 5, torch.bfloat16: 4, torch.float32: 9}.get(dtype)


def format_rules(
    kind: str,
    settings: dict[str, object],
    rules: Sequence[Rule],
    extra: dict[str, dict[str, float]] | None = None,
    digits: int | None = None,
    precision: int | None = None,
    define_terms: bool = False,
) -> str:
    """Print rules under a ``# torchfuzzy <kind> key=value …`` header.

    ``extra`` adds named lines such as ``BIAS: y = 0.1`` after the rules.  With
    ``define_terms`` each distinct term is written once, on a ``TERM <input> <label>: …``
    line, and the rules name it by its label (for rule bases whose rules share terms, like
    ANFIS's grid); otherwise each rule gives its terms in place (one term per rule and input,
    like a GaussianFFN's).
    """
    num = lambda v: _fmt(v, digits, precision)  # noqa: E731

    def term_text(a: Antecedent) -> str:
        if a.mf == "about":
            return f"about {num(a.params['c'])} (±{num(a.params['w'])})"
        return f"{a.mf}(" + ", ".join(f"{k}={num(v)}" for k, v in a.params.items()) + ")"

    head = " ".join(
        f"{k}={','.join(v) if isinstance(v, (list, tuple)) else v}" for k, v in settings.items()
    )
    lines = [f"# torchfuzzy {kind} {head}".rstrip()]
    labels: dict[tuple[str, str], str] = {}  # (input, term text) → its TERM label
    if define_terms:
        for rule in rules:
            for a in rule.antecedents:
                key = (a.input, term_text(a))
                if key in labels:
                    continue
                taken = {label for (i, _), label in labels.items() if i == a.input}
                label = a.label or f"t{len(taken) + 1}"
                base, n = label, 1
                while label in taken:  # two terms of one name: the second gets a suffix
                    n += 1
                    label = f"{base}_{n}"
                labels[key] = label
        inputs = [i for i, _ in labels]
        order = {name: inputs.index(name) for name in dict.fromkeys(inputs)}
        for (name, text), label in sorted(labels.items(), key=lambda kv: order[kv[0][0]]):
            lines.append(f"TERM {name} {label}: {text}")  # input by input
    for rule in rules:
        terms = []
        for a in rule.antecedents:
            if define_terms:
                terms.append(f"{a.input} is {labels[(a.input, term_text(a))]}")
            else:
                label = f"{a.label} " if a.label else ""
                terms.append(f"{a.input} is {label}{term_text(a)}")
        outs = []
        for name, const in rule.consequents.items():
            parts = [f"{num(c)}*{i}" for i, c in rule.coefficients.get(name, {}).items()]
            outs.append(f"{name} = " + " + ".join([*parts, num(const)]))
        attrs = "".join(
            f" ({k})" if v is True else f" ({k} {int(v) if float(v).is_integer() else num(v)})"
            for k, v in rule.attributes.items()
        )
        firing = f"  # firing {rule.firing:.3g}" if rule.firing is not None else ""
        lines.append(f"{rule.name}: IF {' AND '.join(terms)} THEN {', '.join(outs)}{attrs}{firing}")
    for name, values in (extra or {}).items():
        lines.append(f"{name}: " + ", ".join(f"{k} = {num(v)}" for k, v in values.items()))
    return "\n".join(lines) + "\n"


class RuleSyntaxError(ValueError):
    """Bad rule text; the message names the line, column and offending token."""

    def __init__(self, message: str, line_no: int, column: int, line: str) -> None:
        while column < len(line) and line[column] == " ":
            column += 1
        token = line[column:].split(" ")[0] if column < len(line) else "<end of line>"
        super().__init__(
            f"line {line_no}, column {column + 1}: {message} (at {token!r})\n  {line}\n  "
            + " " * column
            + "^"
        )
        self.line_no, self.column = line_no, column


@dataclass
class ParsedRules:
    kind: str
    settings: dict[str, str]
    rules: list[Rule]
    extra: dict[str, dict[str, float]]


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf|nan"

# ----------------------------------------------------------------- the one tokenizer
# Every rule text of the library — a model's (``rules_text``) and a hand-written FIS
# (:mod:`torchfuzzy.fis`) — is read through these tokens: one set of keywords (``IF``, ``IS``,
# ``AND``, ``THEN``, ``TERM`` …, case-insensitive), numbers, names, ``±`` or ``+-``, and
# ``#`` comments to the end of a line.
_TOKEN = re.compile(
    r"(?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
    r"|(?P<name>[A-Za-z_][\w.]*)"
    r"|(?P<symbol>\+-|±|[(),:*+\-=])"
    r"|(?P<space>\s+)"
    r"|(?P<bad>.)"
)
NAME = re.compile(r"[A-Za-z_][\w.]*")


class Line:
    """The tokens of one line with their columns, for error messages."""

    def __init__(self, line: str, line_no: int, names: Sequence[str] = ()) -> None:
        """``names``: variable names from the header that are not plain identifiers (Jang's
        ``x(t-18)``): each is one name token wherever it stands whole."""
        self.line, self.line_no = line, line_no
        self.tokens: list[tuple[str, str, int]] = []
        special = sorted((n for n in names if n and not NAME.fullmatch(n)), key=len, reverse=True)
        pos = 0
        while pos < len(line):
            ends = ("", " ", "\t", ",", "*", "=", ":")
            whole = next(
                (
                    n
                    for n in special
                    if line.startswith(n, pos) and line[pos + len(n) :][:1] in ends
                ),
                None,
            )
            if whole is not None:
                self.tokens.append(("name", whole, pos))
                pos += len(whole)
                continue
            match = _TOKEN.match(line, pos)
            kind = match.lastgroup
            if kind == "bad":
                raise RuleSyntaxError("unexpected character", line_no, match.start(), line)
            if kind != "space":
                self.tokens.append((kind, match.group(), match.start()))
            pos = match.end()
        self.pos = 0

    def error(self, message: str, column: int | None = None) -> RuleSyntaxError:
        if column is None:
            column = self.column()
        return RuleSyntaxError(message, self.line_no, column, self.line)

    def peek(self, ahead: int = 0) -> str | None:
        at = self.pos + ahead
        return self.tokens[at][1] if at < len(self.tokens) else None

    def peek_kind(self, ahead: int = 0) -> str | None:
        at = self.pos + ahead
        return self.tokens[at][0] if at < len(self.tokens) else None

    def at(self, keyword: str) -> bool:
        token = self.peek()
        return token is not None and token.upper() == keyword.upper()

    def has(self, keyword: str) -> bool:
        """``keyword`` anywhere on the line."""
        return any(t[1].upper() == keyword.upper() for t in self.tokens)

    def column(self) -> int:
        return self.tokens[self.pos][2] if self.pos < len(self.tokens) else len(self.line)

    def take(self, what: str) -> str:
        token = self.peek()
        if token is None:
            raise self.error(f"expected {what}")
        self.pos += 1
        return token

    def expect(self, keyword: str, message: str | None = None, column: int | None = None):
        if not self.at(keyword):
            raise self.error(message or f"expected {keyword}", column)
        self.pos += 1

    def name(self, what: str, known: Sequence[str] | set[str] | None = None) -> str:
        if self.peek_kind() != "name":
            raise self.error(f"expected {what}")
        token = self.peek()
        if known is not None and token not in known:
            raise self.error(f"unknown {what}; known: {', '.join(sorted(known))}")
        self.pos += 1
        return token

    def number(self, what: str, finite: bool = False) -> float:
        """An optionally signed number, ``inf`` or ``nan`` (refused with ``finite``)."""
        column, sign = self.column(), 1.0
        if self.peek() in ("-", "+"):
            sign = -1.0 if self.take("sign") == "-" else 1.0
        kind, token = self.peek_kind(), self.peek()
        if kind == "number" or (kind == "name" and token.lower() in ("inf", "nan")):
            self.pos += 1
            value = sign * float(token)
            if finite and not math.isfinite(value):
                raise self.error("expected a finite number", column)
            return value
        raise self.error(f"expected a number for {what}" if what else "expected a number", column)

    def end(self, what: str = "the line") -> None:
        if self.peek() is not None:
            raise self.error(f"unexpected text after {what}")


def _parse_clause(line: Line, defined: dict[tuple[str, str], Antecedent]) -> Antecedent:
    """``input is [label] term`` (the term in place) or ``input is label`` (a TERM line's)."""
    column = line.column()
    variable = line.name("input")
    line.expect("IS", "expected 'input is [label] term'", column)
    label = None
    if not _is_term_start(line):
        label = line.name("a label or a term")
        if not _is_term_start(line):  # a TERM line's label
            if (variable, label) in defined:
                term = defined[(variable, label)]
                return Antecedent(variable, term.mf, dict(term.params), label)
            if line.at("AND") or line.at("THEN"):
                known = sorted(t for v, t in defined if v == variable) or ["none"]
                line.pos -= 1
                raise line.error(f"{variable} has no TERM {label!r}; known: {', '.join(known)}")
            raise line.error("expected 'about C (±W)' or 'mf(param=value, …)'")
    mf, params = _parse_term(line)
    return Antecedent(variable, mf, params, label)


def _parse_term(line: Line) -> tuple[str, dict[str, float]]:
    """``about C (±W)`` (or ``+-``) or ``mf(param=value, …)`` → its kind and parameters."""
    column = line.column()
    if line.at("about"):
        line.take("about")
        center = line.number("", finite=True)
        if line.peek() != "(" or line.peek(1) not in ("±", "+-"):
            raise line.error("expected '(±W)'")
        line.take("(")
        line.take("±")
        width = line.number("", finite=True)
        if line.peek() != ")":
            raise line.error("expected ')'")
        line.take(")")
        return "about", {"c": center, "w": width}
    if line.peek_kind() == "name" and line.peek(1) == "(":
        return parse_membership(line, finite=True, known_only=False)
    raise line.error("expected 'about C (±W)' or 'mf(param=value, …)'", column)


def parse_membership(line: Line, finite: bool, known_only: bool) -> tuple[str, dict[str, float]]:
    """``mf(param=value, …)`` or ``mf(value, …)`` (the parameters in order) at the line's
    position → the function's name and its parameters, checked
    (:func:`~torchfuzzy.membership.check_params`: order, widths, NaN).  ``finite``: refuse
    ``inf`` (a model's terms); otherwise a triangle's or trapezoid's feet may be infinite.
    ``known_only``: refuse a name that is not in
    :data:`~torchfuzzy.membership.MEMBERSHIPS` (a model whose terms are ``about`` refuses
    any explicit one itself)."""
    column = line.column()
    mf = line.take("membership function")
    if known_only and mf not in MEMBERSHIPS:
        raise line.error(f"unknown membership function; valid: {', '.join(MEMBERSHIPS)}", column)
    wanted = MEMBERSHIPS[mf].params if mf in MEMBERSHIPS else ()
    line.take("(")
    params: dict[str, float] = {}
    positional = 0  # parameters given in order, before any given by name
    while line.peek() != ")":
        if line.peek() is None:
            raise line.error("expected ')'")
        if params:
            if line.peek() != ",":
                raise line.error("expected ',' between parameters")
            line.take(",")
        arg_col = line.column()
        if line.peek_kind() == "name" and line.peek(1) == "=":
            key = line.take("parameter")
            line.take("=")
            if key in params or (wanted and key not in wanted):
                raise line.error(f"{mf} takes parameters {', '.join(wanted)}", arg_col)
            params[key] = line.number(key, finite=finite)
        else:
            if not wanted:
                raise line.error("expected param=value", arg_col)
            if positional >= len(wanted) or len(params) > positional:
                raise line.error(f"{mf} takes parameters {', '.join(wanted)}", arg_col)
            params[wanted[positional]] = line.number(wanted[positional], finite=finite)
            positional += 1
    line.take(")")
    if wanted:
        if sorted(params) != sorted(wanted):
            raise line.error(f"{mf} takes parameters {', '.join(wanted)}", column)
        try:
            check_params(mf, params)
        except ValueError as error:
            raise line.error(str(error), column) from None
        params = {p: params[p] for p in wanted}
    return mf, params


def _is_term_start(line: Line) -> bool:
    return line.at("about") or (line.peek_kind() == "name" and line.peek(1) == "(")


def parse_linear(
    line: Line, inputs: Sequence[str] | None = None, expected: str = "expected a number"
) -> tuple[float, dict[str, float]]:
    """A linear expression of the inputs at the line's position — ``0.5*x - 0.25*y + 1``,
    ``2*x+1``, ``x + 1``, ``-x``, ``x + -0.25*y``, ``3`` — → its constant and coefficients.
    Each term is a number, an input, or a number times an input (either way round); numbers
    are finite.  It stops before the first token that continues neither the expression nor a
    term (the caller says what may follow); ``expected`` is the error where a term should
    start.  ``inputs``: the names an input may have (``None``: any name)."""
    constant, coefficients = 0.0, {}
    first = True
    while True:
        column = line.column()
        sign = 1.0
        if line.peek() in ("+", "-", "+-"):
            sign = -1.0 if line.take("sign") in ("-", "+-") else 1.0
            if not first and line.peek() in ("+", "-"):  # a signed term: ``x + -0.25*y``
                sign *= -1.0 if line.take("sign") == "-" else 1.0
        elif not first:
            return constant, coefficients
        if line.peek_kind() == "number" or (line.peek() or "").lower() in ("inf", "nan"):
            value = sign * line.number("", finite=True)
            if line.peek() == "*":
                line.take("*")
                variable = line.name("input", inputs)
                coefficients[variable] = coefficients.get(variable, 0.0) + value
            else:
                constant += value
        elif line.peek_kind() == "name" and (inputs is None or line.peek() in inputs):
            variable = line.take("input")
            value = sign
            if line.peek() == "*":
                line.take("*")
                value = sign * line.number("", finite=True)
            coefficients[variable] = coefficients.get(variable, 0.0) + value
        else:
            raise line.error(expected, column)
        first = False


def parse_rules_text(text: str) -> ParsedRules:
    """Parse text written by :func:`format_rules` (or by hand in the same syntax).

    A term is given in the rule (``q1 is [label] about 0.42 (±0.13)``, ``x is low
    bell(a=…, b=…, c=…)``) or once per variable on a ``TERM`` line (``TERM x1 low: bell(…)``)
    that rules name by its label (``IF x1 is low AND …``).  Keywords are case-insensitive
    (``is``/``IS``); ``#`` starts a comment."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    kind, settings, rules, extra = None, {}, [], {}
    defined: dict[tuple[str, str], Antecedent] = {}
    for line_no, raw in enumerate(text.splitlines(), start=1):
        if raw.lstrip().startswith("#"):
            if kind is None and (header := header_settings(raw, line_no)) is not None:
                kind, settings = header
            continue
        body = raw.split("#", 1)[0].rstrip()
        if not body.strip():
            continue
        inputs = settings["inputs"].split(",") if "inputs" in settings else None
        declared = [*(inputs or []), *settings.get("outputs", "").split(",")]
        line = Line(body, line_no, declared)
        if line.at("TERM"):
            line.take("TERM")
            variable = line.name("input")
            label = line.name("label")
            if line.peek() != ":":
                raise line.error("expected ':' after the label")
            line.take(":")
            if (variable, label) in defined:
                raise line.error(f"term {label!r} of {variable} defined twice", 0)
            mf, params = _parse_term(line)
            line.end("the term")
            defined[(variable, label)] = Antecedent(variable, mf, params, label)
            continue
        if line.peek_kind() != "name" or line.peek(1) != ":":
            raise line.error("expected 'NAME: IF …'", 0)
        name = line.take("rule name")
        line.take(":")
        if not line.at("IF"):  # a named line of values, e.g. ``BIAS: y = 0.1``
            values = {}
            while True:
                out = line.name("name")
                if line.peek() != "=":
                    raise line.error("expected 'name = value'")
                line.take("=")
                values[out] = line.number("", finite=True)
                if line.peek() != ",":
                    break
                line.take(",")
            line.end("the values")
            extra[name] = values
            continue
        line.take("IF")
        if not line.has("THEN"):
            raise line.error("missing THEN", len(body))
        antecedents = [_parse_clause(line, defined)]
        while line.at("AND"):
            line.take("AND")
            antecedents.append(_parse_clause(line, defined))
        line.expect("THEN")
        consequents, coefficients = {}, {}
        while True:
            out = line.name("output")
            if line.peek() != "=":
                raise line.error("expected 'output = value'")
            line.take("=")
            const, coefs = parse_linear(line, inputs)
            consequents[out] = const
            if coefs:
                coefficients[out] = coefs
            if line.peek() != ",":
                break
            line.take(",")
        attributes: dict[str, float | bool] = {}
        while line.peek() == "(":  # ``(count 5)``, ``(fixed)``
            line.take("(")
            key = line.name("an attribute")
            value = True if line.peek() == ")" else line.number("", finite=True)
            if line.peek() != ")":
                raise line.error("expected ')'")
            line.take(")")
            attributes[key] = value
        line.end("the rule")
        rules.append(Rule(name, antecedents, consequents, coefficients, attributes))
    if kind is None:
        raise ValueError("rule text has no '# torchfuzzy <Kind> …' header line")
    return ParsedRules(kind, settings, rules, extra)


class RuleText:
    """Mixin for interpretable modules: :meth:`rules_text` prints ``self.rules(...)`` under
    the ``# torchfuzzy <kind> inputs=… outputs=… <settings>`` header that
    :func:`from_rules_text` reads back.  A model defines ``rules()`` and, where it needs them,
    :meth:`rule_settings` (extra header settings) and :meth:`rule_extra` (lines after the
    rules); its ``rules()`` docstring says what a term means for that model."""

    rule_kind: str  # set by @register_rule_model
    #: write each term once on a TERM line (rules that share terms) instead of in every rule
    define_terms: bool = False

    def rule_settings(self) -> dict[str, object]:
        return {}

    def rule_extra(self, outputs: list[str]) -> dict[str, dict[str, float]] | None:
        return None

    def rules_text(
        self,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        labels: int | Sequence[str] | None = None,
        precision: int | None = None,
        x: Tensor | None = None,
        min_firing: float = 0.0,
    ) -> str:
        """The rule base as text; ``from_rules_text`` rebuilds an equivalent module from it.

        Args:
            input_names, output_names: names to print (default ``x1 …``, ``y1 …``).
            labels: name each term after the nearest of this many labels (or these names).
            precision: decimals to print (default: enough digits to round-trip exactly).
            x, min_firing: measure each rule's mean firing on ``x`` and drop weaker rules.
        """
        inputs, outputs = io_names(self, input_names, output_names)
        settings = {"inputs": inputs, "outputs": outputs, **self.rule_settings()}
        rules = self.rules(input_names, output_names, labels, x, min_firing)
        return format_rules(
            self.rule_kind,
            settings,
            rules,
            self.rule_extra(outputs),
            digits=round_trip_digits(self.dtype),
            precision=precision,
            define_terms=self.define_terms,
        )


#: every model kind that rule text can name: ``kind`` → ``read(text, device, dtype)``
RULE_MODELS: dict[str, Callable[..., torch.nn.Module]] = {}


def register_rule_model(kind: str, reader: str | None = None):
    """Class decorator: :func:`from_rules_text` rebuilds ``kind`` from its text — by
    :func:`parse_rules_text` and ``cls.from_parsed_rules(parsed)`` (the layer models' one
    language), or, for a model with a language of its own, by the classmethod named
    ``reader``, called as ``reader(text, device=, dtype=)`` (the FIS's ``from_text``)."""

    def wrap(cls):
        if reader is None:

            def read(text: str, device=None, dtype=None) -> torch.nn.Module:
                return cls.from_parsed_rules(parse_rules_text(text)).to(device=device, dtype=dtype)

        else:
            read = getattr(cls, reader)
        RULE_MODELS[kind] = read
        cls.rule_kind = kind  # the header name, inherited by subclasses
        return cls

    return wrap


def from_rules_text(text: str, device=None, dtype=None) -> torch.nn.Module:
    """Rebuild the module whose :meth:`rules_text` produced ``text`` — the model its
    ``# torchfuzzy <Kind>`` header names, a :class:`~torchfuzzy.FIS` included
    (``from_rules_text(JOINT_CONTROL_RULES)``).  The module has ``dtype`` (default: torch's
    default dtype, so that it takes the inputs a freshly built module would)."""
    dtype = dtype or torch.get_default_dtype()
    kind = header_kind(text)
    if kind is None:
        parse_rules_text(text)  # names what is missing: the header
    if kind not in RULE_MODELS:
        valid = ", ".join(sorted(RULE_MODELS))
        raise ValueError(f"unknown model kind {kind!r} in the header; valid: {valid}")
    return RULE_MODELS[kind](text, device=device, dtype=dtype)


def _header_words(raw: str) -> list[str] | None:
    """The words of a ``# torchfuzzy <Kind> key=value …`` line (a later ``#`` starts a
    comment), ``None`` for any other line."""
    stripped = raw.lstrip()
    if not stripped.startswith("#"):
        return None
    words = stripped[1:].split("#", 1)[0].split()
    return words if len(words) >= 2 and words[0] == "torchfuzzy" else None


def header_settings(
    raw: str, line_no: int, kind: str | None = None
) -> tuple[str, dict[str, str]] | None:
    """A header line → its kind and ``key=value`` settings (``None`` for any other line, or
    for a header of another kind than ``kind``)."""
    words = _header_words(raw)
    if words is None or (kind is not None and words[1] != kind):
        return None
    settings = {}
    for word in words[2:]:
        key, eq, value = word.partition("=")
        if not eq:
            raise RuleSyntaxError("expected key=value", line_no, raw.find(word), raw)
        settings[key] = value
    return words[1], settings


def header_kind(text: str) -> str | None:
    """The ``<Kind>`` of the first ``# torchfuzzy <Kind> …`` line."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    for raw in text.splitlines():
        if (words := _header_words(raw)) is not None:
            return words[1]
    return None


def names(given: Sequence[str] | None, count: int, stem: str, argument: str) -> list[str]:
    """Input/output names: the user's, checked, or ``x1 … xn``."""
    if given is None:
        return [f"{stem}{i + 1}" for i in range(count)]
    given = list(given)
    if len(given) != count or len(set(given)) != count:
        raise ValueError(f"{argument} must be {count} distinct names, got {given}")
    for n in given:
        if not n or any(ch.isspace() for ch in n) or "," in n:
            raise ValueError(
                f"{argument} entries must be non-empty words without commas, got {n!r}"
            )
    return given


def io_names(
    module, input_names: Sequence[str] | None, output_names: Sequence[str] | None
) -> tuple[list[str], list[str]]:
    """A module's input and output names: the user's, checked, or ``x1 …``, ``y1 …``."""
    return (
        names(input_names, module.in_features, "x", "input_names"),
        names(output_names, module.out_features, "y", "output_names"),
    )


def linguistic_labels(
    centers: Tensor,
    labels: int | Sequence[str],
    low: Tensor | None = None,
    high: Tensor | None = None,
) -> list[list[str]]:
    """Name each term after the nearest of ``k`` labels spread evenly over its input's range.

    Args:
        centers: ``(R, D)`` term centres.
        labels: a count with a built-in set (2, 3, 4, 5, 7) or the label names, low to high.
        low, high: ``(D,)`` input range; default the span of the centres.

    Returns:
        ``R`` lists of ``D`` labels.
    """
    if isinstance(labels, int):
        if labels not in LABEL_SETS:
            raise ValueError(f"labels must be one of {sorted(LABEL_SETS)} or a list of names")
        labels = LABEL_SETS[labels]
    labels = list(labels)
    if len(labels) < 2:
        raise ValueError(f"labels needs at least 2 names, got {labels}")
    centers = centers.detach().double().cpu()
    low = centers.amin(0) if low is None else low.detach().double().cpu()
    high = centers.amax(0) if high is None else high.detach().double().cpu()
    steps = torch.linspace(0, 1, len(labels), dtype=torch.float64)
    anchors = low[None, :] + steps[:, None] * (high - low)[None, :]  # (k, D)
    nearest = (centers[None] - anchors[:, None]).abs().argmin(0)  # (R, D)
    return [[labels[int(i)] for i in row] for row in nearest]


def mean_firing(normalised: Tensor) -> list[float]:
    """Mean normalised firing strength ``(N, R)`` → ``R`` floats (for pruning)."""
    return normalised.detach().double().mean(0).tolist()


def about_rules(
    centers: Tensor,
    widths: Tensor,
    values: Tensor,
    input_names: list[str],
    output_names: list[str],
    labels: int | Sequence[str] | None = None,
    attributes: Sequence[dict[str, float | bool]] | None = None,
    firing: Sequence[float] | None = None,
) -> list[Rule]:
    """Rules with ``about c (±w)`` terms from ``(R, D)`` centres and widths, ``(R, O)`` values."""
    c, w, v = (t.detach().double().cpu().tolist() for t in (centers, widths, values))
    label_rows = linguistic_labels(centers, labels) if labels is not None else None
    rules = []
    for r in range(len(c)):
        antecedents = [
            Antecedent(
                input_names[d],
                "about",
                {"c": c[r][d], "w": w[r][d]},
                label_rows[r][d] if label_rows else None,
            )
            for d in range(len(input_names))
        ]
        rule = Rule(f"R{r + 1}", antecedents, dict(zip(output_names, v[r])))
        if attributes is not None:
            rule.attributes = dict(attributes[r])
        if firing is not None:
            rule.firing = firing[r]
        rules.append(rule)
    return rules


def prune(rules: list[Rule], min_firing: float) -> list[Rule]:
    """Drop rules whose measured mean firing strength is below ``min_firing``."""
    return [r for r in rules if r.firing is None or r.firing >= min_firing]


def about_tensors(parsed: ParsedRules) -> tuple[Tensor, Tensor, Tensor, list[str], list[str]]:
    """Inverse of :func:`about_rules`: centres, widths ``(R, D)``, values ``(R, O)`` (float64),
    and the input and output names from the header."""
    if "inputs" not in parsed.settings or "outputs" not in parsed.settings:
        raise ValueError(f"{parsed.kind} rule text header must give inputs=… and outputs=…")
    inputs = parsed.settings["inputs"].split(",")
    outputs = parsed.settings["outputs"].split(",")
    if not parsed.rules:
        raise ValueError(f"{parsed.kind} rule text holds no rules")
    centers, widths, values = [], [], []
    for rule in parsed.rules:
        terms = {a.input: a for a in rule.antecedents}
        if sorted(terms) != sorted(inputs) or len(rule.antecedents) != len(inputs):
            raise ValueError(
                f"rule {rule.name} must have one term for each input {inputs}, "
                f"got {[a.input for a in rule.antecedents]}"
            )
        if any(a.mf != "about" for a in rule.antecedents):
            raise ValueError(f"rule {rule.name}: {parsed.kind} terms must be 'about C (±W)'")
        if sorted(rule.consequents) != sorted(outputs) or rule.coefficients:
            raise ValueError(
                f"rule {rule.name} must give a constant for each output {outputs}, "
                f"got {list(rule.consequents)}"
            )
        centers.append([terms[i].params["c"] for i in inputs])
        widths.append([terms[i].params["w"] for i in inputs])
        values.append([rule.consequents[o] for o in outputs])
    as_t = lambda rows: torch.tensor(rows, dtype=torch.float64)  # noqa: E731
    return as_t(centers), as_t(widths), as_t(values), inputs, outputs
