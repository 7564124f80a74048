"""Rules a person can read, and back.

Interpretable modules turn their parameters into :class:`Rule` objects and print them as::

    # torchfuzzy GaussianFFN inputs=q1,q2 outputs=dq1,dq2
    R1: IF q1 is about 0.42 (±0.13) AND q2 is about -1.2 (±0.5) THEN dq1 = 0.031, dq2 = -0.004

The first line names the model kind and the settings needed to rebuild it; :func:`from_rules_text`
parses the text back into an equivalent module.  An antecedent term is either ``about C (±W)``
(a Gaussian-type term whose exact form the model kind defines) or an explicit membership
function such as ``bell(a=0.18, b=2.05, c=0.48)``; either may carry a linguistic label
(``q1 is low about 0.42 (±0.13)``).  By default numbers are printed with enough digits to
round-trip the module's dtype exactly; ``precision=k`` prints ``k`` decimals for reading.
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
) -> str:
    """Print rules under a ``# torchfuzzy <kind> key=value …`` header.

    ``extra`` adds named lines such as ``BIAS: y = 0.1`` after the rules.
    """
    num = lambda v: _fmt(v, digits, precision)  # noqa: E731
    head = " ".join(
        f"{k}={','.join(v) if isinstance(v, (list, tuple)) else v}" for k, v in settings.items()
    )
    lines = [f"# torchfuzzy {kind} {head}".rstrip()]
    for rule in rules:
        terms = []
        for a in rule.antecedents:
            label = f"{a.label} " if a.label else ""
            if a.mf == "about":
                term = f"about {num(a.params['c'])} (±{num(a.params['w'])})"
            else:
                term = f"{a.mf}(" + ", ".join(f"{k}={num(v)}" for k, v in a.params.items()) + ")"
            terms.append(f"{a.input} is {label}{term}")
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
_NAME = r"[A-Za-z_][\w.()\-\[\]]*?"
_ABOUT = re.compile(rf"about\s+(?P<c>{_NUM})\s*\((?:±|\+-)\s*(?P<w>{_NUM})\)$")  # ± or +-
_MF = re.compile(r"(?P<mf>[A-Za-z_]\w*)\((?P<args>[^)]*)\)$")
_CLAUSE = re.compile(
    r"(?P<input>\S+)\s+is\s+(?:(?!about\s)(?P<label>[A-Za-z_]\w*)\s+)?(?P<term>.+)$"
)
_ATTR = re.compile(rf"\s*\((?P<key>[A-Za-z_]\w*)(?:\s+(?P<value>{_NUM}))?\)\s*$")


def _number(text: str, line_no: int, column: int, line: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise RuleSyntaxError("expected a number", line_no, column, line) from None
    if not math.isfinite(value):
        raise RuleSyntaxError("expected a finite number", line_no, column, line)
    return value


def _parse_linear(
    text: str, offset: int, line_no: int, line: str
) -> tuple[float, dict[str, float]]:
    """``c1*x1 + c2*x2 + c0`` (or a single constant) → constant and coefficients."""
    const, coefficients = 0.0, {}
    pos = offset
    for raw in re.split(r"\s\+\s", text):
        col = line.find(raw, pos)
        pos = col + len(raw)
        token = raw.strip()
        if "*" in token:
            coef, _, name = token.partition("*")
            coefficients[name.strip()] = _number(coef, line_no, col, line)
        else:
            const += _number(token, line_no, col, line)
    return const, coefficients


def parse_rules_text(text: str) -> ParsedRules:
    """Parse text written by :func:`format_rules` (or by hand in the same syntax)."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    kind, settings, rules, extra = None, {}, [], {}
    for line_no, line in enumerate(text.splitlines(), start=1):
        body = line.split("  #", 1)[0].rstrip()
        if not body.strip():
            continue
        if body.lstrip().startswith("#"):
            words = body.lstrip("# ").split()
            if kind is None and len(words) >= 2 and words[0] == "torchfuzzy":
                kind = words[1]
                for word in words[2:]:
                    key, eq, value = word.partition("=")
                    if not eq:
                        col = line.find(word)
                        raise RuleSyntaxError("expected key=value", line_no, col, line)
                    settings[key] = value
            continue
        name, colon, rest = body.partition(":")
        if not colon:
            raise RuleSyntaxError("expected 'NAME: IF …'", line_no, 0, line)
        start = len(name) + 1
        if not rest.strip().startswith("IF"):
            values = {}
            pos = start
            for item in rest.split(","):
                col = line.find(item, pos)
                pos = col + len(item)
                out, eq, value = item.partition("=")
                if not eq:
                    raise RuleSyntaxError("expected 'name = value'", line_no, col, line)
                values[out.strip()] = _number(value, line_no, col + len(out) + 1, line)
            extra[name.strip()] = values
            continue
        if_col = line.index("IF", start)
        then_col = line.find(" THEN ", if_col)
        if then_col < 0:
            raise RuleSyntaxError("missing THEN", line_no, len(body), line)
        antecedents = []
        pos = if_col + 2
        for clause in line[if_col + 2 : then_col].split(" AND "):
            col = line.find(clause.strip(), pos)
            pos = col + len(clause.strip())
            match = _CLAUSE.match(clause.strip())
            if not match:
                raise RuleSyntaxError("expected 'input is [label] term'", line_no, col, line)
            term = match["term"].strip()
            term_col = col + match.start("term")
            if about := _ABOUT.match(term):
                params = {
                    name: _number(about[name], line_no, term_col + about.start(name), line)
                    for name in ("c", "w")
                }
                mf = "about"
            elif call := _MF.match(term):
                mf, params = call["mf"], {}
                for arg in filter(None, (a.strip() for a in call["args"].split(","))):
                    key, eq, value = arg.partition("=")
                    arg_col = line.find(arg, term_col)
                    if not eq:
                        raise RuleSyntaxError("expected param=value", line_no, arg_col, line)
                    params[key.strip()] = _number(value, line_no, arg_col + len(key) + 1, line)
                if mf in MEMBERSHIPS:  # models whose terms are 'about' refuse it later
                    wanted = MEMBERSHIPS[mf].params
                    if sorted(params) != sorted(wanted):
                        message = f"{mf} takes parameters {', '.join(wanted)}"
                        raise RuleSyntaxError(message, line_no, term_col, line)
                    try:
                        check_params(mf, params)
                    except ValueError as error:
                        raise RuleSyntaxError(str(error), line_no, term_col, line) from None
            elif term.startswith("about "):
                rest = term[len("about ") :].lstrip()
                rest_col = term_col + len(term) - len(rest)
                center = rest.split(" ")[0]
                if not re.fullmatch(_NUM, center):
                    raise RuleSyntaxError("expected a number", line_no, rest_col, line)
                raise RuleSyntaxError("expected '(±W)'", line_no, rest_col + len(center) + 1, line)
            else:
                raise RuleSyntaxError(
                    "expected 'about C (±W)' or 'mf(param=value, …)'", line_no, term_col, line
                )
            antecedents.append(Antecedent(match["input"], mf, params, match["label"]))
        consequent_text = body[then_col + len(" THEN ") :]
        attributes: dict[str, float | bool] = {}
        while attr := _ATTR.search(consequent_text):
            value = attr["value"]
            attributes = {attr["key"]: True if value is None else float(value), **attributes}
            consequent_text = consequent_text[: attr.start()]
        consequents, coefficients = {}, {}
        pos = then_col + len(" THEN ")
        for item in consequent_text.split(","):
            col = line.find(item.strip(), pos)
            pos = col + len(item.strip())
            out, eq, expr = item.partition("=")
            if not eq:
                raise RuleSyntaxError("expected 'output = value'", line_no, col, line)
            const, coefs = _parse_linear(expr, col + len(out) + 1, line_no, line)
            consequents[out.strip()] = const
            if coefs:
                coefficients[out.strip()] = coefs
        rules.append(Rule(name.strip(), antecedents, consequents, coefficients, attributes))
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
        )


RULE_MODELS: dict[str, Callable[[ParsedRules], torch.nn.Module]] = {}


def register_rule_model(kind: str):
    """Class decorator: ``cls.from_parsed_rules(parsed)`` rebuilds ``kind`` from its text."""

    def wrap(cls):
        RULE_MODELS[kind] = cls.from_parsed_rules
        cls.rule_kind = kind  # the header name, inherited by subclasses
        return cls

    return wrap


def from_rules_text(text: str, device=None, dtype=None) -> torch.nn.Module:
    """Rebuild the module whose :meth:`rules_text` produced ``text``."""
    parsed = parse_rules_text(text)
    if parsed.kind not in RULE_MODELS:
        valid = ", ".join(sorted(RULE_MODELS))
        raise ValueError(f"unknown model kind {parsed.kind!r} in the header; valid: {valid}")
    module = RULE_MODELS[parsed.kind](parsed)
    return module.to(device=device, dtype=dtype) if (device or dtype) else module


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
