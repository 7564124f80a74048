"""pyfuzzylite's FuzzyLite Language (FLL): export and import of a :class:`~torchfuzzy.FIS`.

FLL is the text format of fuzzylite and pyfuzzylite (https://fuzzylite.com/fll-fld/)::

    Engine: tipping
    InputVariable: service
      enabled: true
      range: 0 10
      lock-range: false
      term: poor Gaussian 0 1.5
    OutputVariable: tip
      …
      aggregation: Maximum
      defuzzifier: Centroid 100
      default: nan
    RuleBlock: rules
      conjunction: Minimum
      disjunction: Maximum
      implication: Minimum
      activation: General
      rule: if service is poor or food is rancid then tip is cheap

What translates, both ways:

- terms: ``Triangle``, ``Trapezoid``, ``Gaussian``, ``Bell``, ``Sigmoid`` (inputs and Mamdani
  outputs), ``Constant`` and ``Linear`` (Sugeno outputs); a variable's ``range`` and
  ``lock-range`` (our ``RANGE … clip``);
- every norm of :mod:`torchfuzzy.membership` (:data:`T_NORM_NAMES`, :data:`S_NORM_NAMES`)
  as conjunction, disjunction, implication and aggregation; the hedges; rule weights
  (``with w``); parentheses;
- the defuzzifiers (:data:`DEFUZZIFIER_NAMES`), the centroid's resolution and ``default``.

pyfuzzylite integrates a Mamdani output by the midpoint rule on ``resolution`` intervals, so an
imported system gets ``integration=midpoint`` and evaluates to pyfuzzylite's numbers.  A
system that integrates by the trapezoid rule (our default) exports with a warning: pyfuzzylite
will then differ from it by the quadrature error (``O(h²)``, about ``1e-6`` at 1001 points).

What FLL can hold that a :class:`~torchfuzzy.FIS` cannot is refused with a clear error
naming the line: other term types, term heights, disabled variables or rule blocks,
``lock-previous``, activation methods other than ``General``, settings that differ between
outputs or rule blocks, and hedges in a consequent (pyfuzzylite applies them to the rule's
firing degree; :class:`~torchfuzzy.FIS` to the output set, MATLAB's reading of
``THEN y IS NOT big``), which neither direction translates.
"""

from __future__ import annotations

import math
import warnings

from torchfuzzy.fis_text import (
    FISDefinition,
    Range,
    Term,
    fis_definition,
    format_expression,
    format_number,
    parse_rule,
)
from torchfuzzy.function import Function
from torchfuzzy.membership import MEMBERSHIPS, check_params
from torchfuzzy.rules import Line

# our name → pyfuzzylite's class name
T_NORM_NAMES = {
    "min": "Minimum",
    "product": "AlgebraicProduct",
    "lukasiewicz": "BoundedDifference",
    "einstein": "EinsteinProduct",
    "hamacher": "HamacherProduct",
    "drastic": "DrasticProduct",
    "nilpotent": "NilpotentMinimum",
}
S_NORM_NAMES = {
    "max": "Maximum",
    "probor": "AlgebraicSum",
    "bounded_sum": "BoundedSum",
    "unbounded_sum": "UnboundedSum",
    "normalized_sum": "NormalizedSum",
    "einstein": "EinsteinSum",
    "hamacher": "HamacherSum",
    "drastic": "DrasticSum",
    "nilpotent": "NilpotentMaximum",
}
DEFUZZIFIER_NAMES = {
    "centroid": "Centroid",
    "bisector": "Bisector",
    "mom": "MeanOfMaximum",
    "som": "SmallestOfMaximum",
    "lom": "LargestOfMaximum",
    "wtaver": "WeightedAverage",
    "wtsum": "WeightedSum",
}
# our membership function → (FLL term type, its parameters in FLL's order)
TERM_NAMES = {
    "triangular": ("Triangle", ("a", "b", "c")),
    "trapezoidal": ("Trapezoid", ("a", "b", "c", "d")),
    "gaussian": ("Gaussian", ("c", "sigma")),
    "bell": ("Bell", ("c", "a", "b")),
    "sigmoid": ("Sigmoid", ("c", "a")),
}
_INTEGRAL = ("centroid", "bisector", "mom", "som", "lom")


def format_fll(fis: Function, name: str = "torchfuzzy") -> str:
    """``fis``, a :class:`~torchfuzzy.FIS`, as FLL text (numbers written to round-trip
    float64 exactly).  (This module does not import the FIS, which imports it.)"""
    if fis.type == "mamdani" and fis.integration != "midpoint":
        warnings.warn(
            "this system integrates its outputs by the trapezoid rule and pyfuzzylite by the "
            "midpoint rule: pyfuzzylite's outputs will differ by the quadrature error; build "
            "it with integration=midpoint for the same numbers",
            UserWarning,
            stacklevel=3,
        )
    if any(c.hedges for rule in fis.rule_list for c in rule.consequents):
        raise ValueError(
            "FLL cannot hold this system's hedged consequents: pyfuzzylite applies a "
            "consequent's hedges to the rule's firing degree, torchfuzzy to the output set "
            "(MATLAB's reading of 'THEN y IS NOT big'); move the hedge into the antecedent"
        )
    inputs = fis._current_terms("in")
    outputs = fis._current_terms("out")
    lines = [f"Engine: {name}"]
    for variable in fis.input_names:
        lines += _variable("InputVariable", variable, fis.ranges.get(variable))
        lines += [_term(t, fis.input_names) for t in inputs if t.variable == variable]
    for variable in fis.output_names:
        lines += _variable("OutputVariable", variable, fis.ranges.get(variable))
        if fis.type == "mamdani":
            aggregation = S_NORM_NAMES[fis.aggregation_name]
            defuzzifier = f"{DEFUZZIFIER_NAMES[fis.defuzzification]} {fis.resolution}"
        else:
            aggregation, defuzzifier = "none", DEFUZZIFIER_NAMES[fis.defuzzification]
        lines += [
            f"  aggregation: {aggregation}",
            f"  defuzzifier: {defuzzifier}",
            f"  default: {format_number(fis.default)}",
            "  lock-previous: false",
        ]
        lines += [_term(t, fis.input_names) for t in outputs if t.variable == variable]
    implication = T_NORM_NAMES[fis.implication_name] if fis.type == "mamdani" else "none"
    lines += [
        "RuleBlock: rules",
        "  enabled: true",
        f"  conjunction: {T_NORM_NAMES[fis.and_name]}",
        f"  disjunction: {S_NORM_NAMES[fis.or_name]}",
        f"  implication: {implication}",
        "  activation: General",
    ]
    for rule in fis.rule_list:
        consequents = " and ".join(format_expression(c, lower=True) for c in rule.consequents)
        weight = f" with {format_number(rule.weight)}" if rule.weight != 1 else ""
        antecedent = format_expression(rule.antecedent, lower=True)
        lines.append(f"  rule: if {antecedent} then {consequents}{weight}")
    return "\n".join(lines) + "\n"


def _variable(kind: str, name: str, span: Range | None) -> list[str]:
    low, high = (span.low, span.high) if span else (-math.inf, math.inf)
    lock = "true" if span is not None and span.clip else "false"
    return [
        f"{kind}: {name}",
        "  enabled: true",
        f"  range: {format_number(low)} {format_number(high)}",
        f"  lock-range: {lock}",
    ]


def _term(term: Term, inputs: list[str]) -> str:
    if term.mf is None:
        if not term.coefficients:
            return f"  term: {term.name} Constant {format_number(term.constant)}"
        values = [term.coefficients.get(i, 0.0) for i in inputs] + [term.constant]
        return f"  term: {term.name} Linear " + " ".join(format_number(v) for v in values)
    kind, order = TERM_NAMES[term.mf]
    return f"  term: {term.name} {kind} " + " ".join(format_number(term.params[p]) for p in order)


class FllError(ValueError):
    """FLL text this library cannot read; the message names the line."""

    def __init__(self, message: str, line_no: int, line: str) -> None:
        super().__init__(f"FLL line {line_no}: {message}\n  {line.strip()}")


def parse_fll(text: str) -> FISDefinition:
    """FLL text → the definition a :class:`~torchfuzzy.FIS` is built from."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    inputs: list[str] = []
    outputs: list[str] = []
    terms: list[Term] = []
    ranges: dict[str, Range] = {}
    rule_lines: list[tuple[int, str, str]] = []
    per_output: dict[str, dict[str, str]] = {}
    blocks: list[dict[str, str]] = []
    section, current = None, None
    for line_no, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("#", 1)[0].strip()
        if not body:
            continue
        key, colon, value = body.partition(":")
        key, value = key.strip(), value.strip()
        if not colon:
            raise FllError("expected 'key: value'", line_no, raw)
        if key == "Engine":
            section = "engine"
        elif key in ("InputVariable", "OutputVariable"):
            if not value or value in inputs + outputs:
                raise FllError(f"a variable needs a new name, got {value!r}", line_no, raw)
            section, current = key, value
            (inputs if key == "InputVariable" else outputs).append(value)
            if key == "OutputVariable":
                per_output[value] = {}
        elif key == "RuleBlock":
            section = "rules"
            blocks.append({})
        elif section is None:
            raise FllError("expected 'Engine:' first", line_no, raw)
        elif key == "description":
            continue
        elif key == "enabled":
            if value != "true":
                raise FllError("disabled variables and rule blocks are not supported", line_no, raw)
        elif section in ("InputVariable", "OutputVariable"):
            _variable_line(key, value, current, section, line_no, raw, terms, ranges, per_output)
        elif section == "rules":
            if key == "rule":
                rule_lines.append((line_no, raw, value))
            elif key in ("conjunction", "disjunction", "implication", "activation"):
                blocks[-1][key] = value
            else:
                raise FllError(f"unknown rule block property {key!r}", line_no, raw)
        else:
            raise FllError(f"unexpected {key!r} in the engine section", line_no, raw)
    if not inputs or not outputs:
        raise ValueError("FLL text needs at least one InputVariable and one OutputVariable")
    for term in terms:  # Linear coefficients follow the inputs in order, then the constant
        numbers = term.coefficients.pop("__linear__", None)
        if numbers is not None:
            if len(numbers) != len(inputs) + 1:
                raise ValueError(
                    f"FLL Linear term {term.name} of {term.variable} needs {len(inputs) + 1} "
                    f"values (one per input, then the constant), got {len(numbers)}"
                )
            term.coefficients = {i: c for i, c in zip(inputs, numbers) if c}
            term.constant = numbers[-1]
    settings = _settings(inputs, outputs, per_output, blocks)
    rules = []
    for line_no, raw, value in rule_lines:
        line = Line(value, line_no)
        try:
            rules.append(parse_rule(line, len(rules) + 1, inputs, outputs, terms))
        except ValueError as error:
            raise FllError(str(error), line_no, raw) from None
        if any(c.hedges for c in rules[-1].consequents):
            raise FllError(
                "hedges in a consequent are not supported (pyfuzzylite applies them to the "
                "rule's firing degree, torchfuzzy to the output set)",
                line_no,
                raw,
            )
    if not rules:
        raise ValueError("FLL text holds no rules")
    return fis_definition(settings, terms, ranges, rules)


def _variable_line(key, value, variable, section, line_no, raw, terms, ranges, per_output):
    if key == "range":
        parts = value.split()
        try:
            low, high = (float(p) for p in parts)
        except ValueError:
            raise FllError("range needs two numbers", line_no, raw) from None
        if low > high:
            raise FllError("range needs low <= high", line_no, raw)
        # an empty range (pyfuzzylite's examples give Sugeno outputs 'range: 0 0') or an
        # unbounded one bounds nothing
        if low < high and (math.isfinite(low) or math.isfinite(high)):
            ranges[variable] = Range(low, high, ranges.get(variable, Range(0, 1)).clip)
    elif key == "lock-range":
        if value not in ("true", "false"):
            raise FllError("lock-range is true or false", line_no, raw)
        if value == "true":
            if variable not in ranges:
                raise FllError("lock-range needs a range with low < high before it", line_no, raw)
            ranges[variable].clip = True
    elif key == "term":
        term = _parse_term(value, variable, section, line_no, raw)
        if any(t.variable == variable and t.name == term.name for t in terms):
            raise FllError(f"term {term.name!r} of {variable} is defined twice", line_no, raw)
        terms.append(term)
    elif section == "OutputVariable" and key in ("aggregation", "defuzzifier", "default"):
        per_output[variable][key] = value
    elif section == "OutputVariable" and key == "lock-previous":
        if value != "false":
            raise FllError("lock-previous is not supported", line_no, raw)
    else:
        raise FllError(f"unknown variable property {key!r}", line_no, raw)


def _parse_term(value: str, variable: str, section: str, line_no: int, raw: str) -> Term:
    parts = value.split()
    if len(parts) < 2:
        raise FllError("a term is 'name Type parameters…'", line_no, raw)
    name, kind, args = parts[0], parts[1], parts[2:]
    try:
        numbers = [float(a) for a in args]
    except ValueError:
        raise FllError("term parameters must be numbers", line_no, raw) from None
    if kind in ("Constant", "Linear"):
        if section != "OutputVariable":
            raise FllError(f"{kind} terms belong to Sugeno outputs", line_no, raw)
        if kind == "Constant":
            if len(numbers) != 1:
                raise FllError("Constant takes one value", line_no, raw)
            return Term(variable, name, None, {}, numbers[0], {})
        return Term(variable, name, None, {}, 0.0, {"__linear__": numbers})  # resolved below
    ours = {fll: (mf, order) for mf, (fll, order) in TERM_NAMES.items()}
    if kind not in ours:
        supported = ", ".join([*ours, "Constant", "Linear"])
        raise FllError(f"unsupported term type {kind!r}; supported: {supported}", line_no, raw)
    mf, order = ours[kind]
    if len(numbers) == len(order) + 1:
        raise FllError("term heights are not supported", line_no, raw)
    if len(numbers) != len(order):
        raise FllError(f"{kind} takes {len(order)} parameters ({', '.join(order)})", line_no, raw)
    params = dict(zip(order, numbers))
    try:
        check_params(mf, params)
    except ValueError as error:
        raise FllError(str(error), line_no, raw) from None
    return Term(variable, name, mf, {p: params[p] for p in MEMBERSHIPS[mf].params})


def _settings(inputs, outputs, per_output, blocks) -> dict[str, str]:
    """The header settings, checked to be one value across outputs and rule blocks."""
    by_name = {fll: ours for ours, fll in DEFUZZIFIER_NAMES.items()}
    t_names = {fll: ours for ours, fll in T_NORM_NAMES.items()}
    s_names = {fll: ours for ours, fll in S_NORM_NAMES.items()}

    def one(values: list[str], what: str) -> str:
        if len(set(values)) > 1:
            raise ValueError(f"FLL {what} differs between outputs or rule blocks: {values}")
        return values[0]

    for output, props in per_output.items():
        if "defuzzifier" not in props:
            raise ValueError(f"FLL output {output} has no defuzzifier")
    defuzz = one([per_output[o]["defuzzifier"] for o in outputs], "defuzzifier")
    kind, _, resolution = defuzz.partition(" ")
    if kind not in by_name:
        raise ValueError(f"unsupported FLL defuzzifier {kind!r}; supported: {', '.join(by_name)}")
    method = by_name[kind]
    settings = {
        "inputs": ",".join(inputs),
        "outputs": ",".join(outputs),
        "defuzzification": method,
        "default": one([per_output[o].get("default", "nan") for o in outputs], "default"),
    }
    if method in _INTEGRAL:
        settings["type"] = "mamdani"
        # pyfuzzylite's integral defuzzifiers default to 1000 intervals
        settings["resolution"] = resolution.split()[0] if resolution else "1000"
        settings["integration"] = "midpoint"
        aggregation = one([per_output[o].get("aggregation", "Maximum") for o in outputs],
                          "aggregation")  # fmt: skip
        if aggregation not in s_names:
            raise ValueError(f"unsupported FLL aggregation {aggregation!r}")
        settings["aggregation"] = s_names[aggregation]
    else:
        settings["type"] = "sugeno"
    if not blocks:
        raise ValueError("FLL text has no RuleBlock")
    for key, names, default in (
        ("conjunction", t_names, "min"),
        ("disjunction", s_names, "max"),
        ("implication", t_names, "min"),
    ):
        value = one([b.get(key, "none") for b in blocks], key)
        if value in ("none", ""):
            ours = default
        elif value in names:
            ours = names[value]
        else:
            raise ValueError(f"unsupported FLL {key} {value!r}; supported: {', '.join(names)}")
        settings[{"conjunction": "and", "disjunction": "or", "implication": "implication"}[key]] = (
            ours
        )
    activation = one([b.get("activation", "General") for b in blocks], "activation")
    if activation.split()[0] != "General":
        raise ValueError(f"unsupported FLL activation {activation!r}; supported: General")
    if settings["type"] == "sugeno":
        del settings["implication"]
    return settings
