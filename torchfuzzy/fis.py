"""Hand-written fuzzy rule bases: Mamdani and Sugeno inference (thesis §2.3.2, Table 8.2).

A rule base is text::

    # torchfuzzy FIS type=mamdani inputs=tip_angle,tip_radius outputs=command
    TERM tip_angle negative: sigmoid(a=-12, c=0)
    TERM tip_angle positive: sigmoid(a=12, c=0)
    TERM tip_radius near: sigmoid(a=-20, c=0.8)
    TERM tip_radius far: sigmoid(a=20, c=0.8)
    RANGE command: -2 2
    TERM command minus: triangular(a=-2, b=-1, c=0)
    TERM command plus: triangular(a=0, b=1, c=2)
    R1: IF tip_angle IS negative AND tip_radius IS near THEN command IS minus
    R2: IF tip_angle IS positive OR tip_radius IS NOT near THEN command IS plus

- ``TERM <variable> <name>: <mf>(param=value, …)`` defines a linguistic term with any
  membership function of :data:`torchfuzzy.membership.MEMBERSHIPS`.  Output terms of a
  Sugeno system are a constant or a linear equation instead: ``TERM command minus: -1`` or
  ``TERM speed fast: 0.5*tip_radius + 1``.
- ``RANGE <output>: low high`` is the universe of a Mamdani output (defuzzified on
  ``resolution`` points).
- A rule (the name before ``:`` is optional) joins clauses ``<input> IS [NOT] <term>`` with
  ``AND`` (the T-norm) or ``OR`` (the S-norm) — one connective per rule — and concludes
  ``<output> IS <term>`` for one or more outputs separated by commas; an optional
  ``WEIGHT w`` ends it.  Inputs a rule does not mention do not matter to it.
- Header settings: ``type`` (``mamdani``/``sugeno``), ``and`` (``min``/``product``), ``or``
  (``max``/``probor``), ``implication`` (``min``/``product``), ``aggregation``
  (``max``/``sum``/``probor``), ``defuzzification`` (Mamdani: ``centroid``, ``bisector``,
  ``mom``, ``som``, ``lom``; Sugeno: ``wtaver``, ``wtsum``), ``resolution``, and ``default``
  (a number or ``nan``): the output where no rule fires (default ``nan``, pyfuzzylite's
  convention; a forward in which it happens warns once per system).
- The Mamdani centroid integrates by the trapezoid rule on the ``resolution`` points (the
  end points weigh half), so that a piecewise-linear output set's centroid is exact to
  ``O(h²)``.

Errors in the text raise :class:`~torchfuzzy.rules.RuleSyntaxError` with the line, the column
and the offending token.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchfuzzy._validation import choose
from torchfuzzy.function import Function
from torchfuzzy.membership import MEMBERSHIPS, S_NORMS, T_NORMS
from torchfuzzy.rules import _MF, _NUM, RuleSyntaxError

# Table 8.2: one joint's command from the angle to the next joint, the tip's angle and its
# radius in the joint's normalised polar frame (Fig 8.3; target at unit distance, angle 0).
JOINT_CONTROL_RULES = """\
# torchfuzzy FIS type=mamdani inputs=next_joint_angle,tip_angle,tip_radius outputs=command
TERM next_joint_angle small: sigmoid(a=-12, c=1.5707963)
TERM next_joint_angle large: sigmoid(a=12, c=1.5707963)
TERM tip_angle negative: sigmoid(a=-12, c=0)
TERM tip_angle positive: sigmoid(a=12, c=0)
TERM tip_radius near: sigmoid(a=-20, c=0.8)
TERM tip_radius far: sigmoid(a=20, c=0.8)
RANGE command: -2 2
TERM command minus: triangular(a=-2, b=-1, c=0)
TERM command plus: triangular(a=0, b=1, c=2)
R1: IF next_joint_angle IS small AND tip_angle IS negative AND tip_radius IS near THEN command IS minus
R2: IF next_joint_angle IS small AND tip_angle IS negative AND tip_radius IS far THEN command IS plus
R3: IF next_joint_angle IS small AND tip_angle IS positive AND tip_radius IS near THEN command IS minus
R4: IF next_joint_angle IS small AND tip_angle IS positive AND tip_radius IS far THEN command IS plus
R5: IF next_joint_angle IS large AND tip_angle IS negative AND tip_radius IS near THEN command IS minus
R6: IF next_joint_angle IS large AND tip_angle IS negative AND tip_radius IS far THEN command IS minus
R7: IF next_joint_angle IS large AND tip_angle IS positive AND tip_radius IS near THEN command IS minus
R8: IF next_joint_angle IS large AND tip_angle IS positive AND tip_radius IS far THEN command IS plus
"""  # noqa: E501

IMPLICATIONS = {"min": torch.minimum, "product": torch.mul}
AGGREGATIONS = {
    "max": lambda m: m.amax(1),
    "sum": lambda m: m.sum(1).clamp_max(1.0),
    "probor": lambda m: 1.0 - (1.0 - m).prod(1),
}
MAMDANI_DEFUZZ = ("centroid", "bisector", "mom", "som", "lom")
SUGENO_DEFUZZ = ("wtaver", "wtsum")


@dataclass
class Term:
    variable: str
    name: str
    mf: str | None  # a membership function name, or None for a Sugeno linear output
    params: dict[str, float] = field(default_factory=dict)
    constant: float = 0.0
    coefficients: dict[str, float] = field(default_factory=dict)


@dataclass
class Clause:
    variable: str
    term: str
    negated: bool = False


@dataclass
class FuzzyRule:
    name: str
    antecedents: list[Clause]
    connective: str  # "AND" or "OR"
    consequents: list[Clause]
    weight: float = 1.0


class _Line:
    """Whitespace tokens of one line with their columns, for error messages."""

    def __init__(self, line: str, line_no: int) -> None:
        self.line, self.line_no = line, line_no
        self.tokens = [(m.group(), m.start()) for m in re.finditer(r"[^\s,]+|,", line)]
        self.pos = 0

    def error(self, message: str, column: int | None = None) -> RuleSyntaxError:
        if column is None:
            column = self.tokens[self.pos][1] if self.pos < len(self.tokens) else len(self.line)
        return RuleSyntaxError(message, self.line_no, column, self.line)

    def peek(self) -> str | None:
        return self.tokens[self.pos][0] if self.pos < len(self.tokens) else None

    def take(self, what: str) -> str:
        token = self.peek()
        if token is None:
            raise self.error(f"expected {what}")
        self.pos += 1
        return token

    def expect(self, keyword: str) -> None:
        token = self.peek()
        if token is None or token.upper() != keyword:
            raise self.error(f"expected {keyword}")
        self.pos += 1


def _word(line: _Line, what: str, known: set[str] | None = None) -> str:
    token = line.take(what)
    if known is not None and token not in known:
        line.pos -= 1
        raise line.error(f"unknown {what}; known: {', '.join(sorted(known))}")
    return token


def parse_fis_text(text: str) -> tuple[dict[str, str], list[Term], dict[str, tuple], list]:
    """Parse rule-base text into header settings, terms, output ranges and rules."""
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    settings: dict[str, str] | None = None
    terms: list[Term] = []
    ranges: dict[str, tuple[float, float]] = {}
    rules: list[FuzzyRule] = []
    inputs: list[str] = []
    outputs: list[str] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("  #", 1)[0].rstrip()
        if not body.strip():
            continue
        if body.lstrip().startswith("#"):
            words = body.lstrip("# ").split()
            if settings is None and words[:2] == ["torchfuzzy", "FIS"]:
                settings = {}
                for word in words[2:]:
                    key, eq, value = word.partition("=")
                    if not eq:
                        raise RuleSyntaxError("expected key=value", line_no, raw.find(word), raw)
                    settings[key] = value
                for key in ("inputs", "outputs"):
                    if key not in settings:
                        raise RuleSyntaxError(f"header must give {key}=…", line_no, 0, raw)
                inputs = settings["inputs"].split(",")
                outputs = settings["outputs"].split(",")
            continue
        if settings is None:
            raise RuleSyntaxError(
                "expected the '# torchfuzzy FIS inputs=… outputs=…' header first", line_no, 0, raw
            )
        line = _Line(body, line_no)
        head = line.peek()
        if head == "TERM":
            line.take("TERM")
            variable = _word(line, "variable", set(inputs) | set(outputs))
            name = line.take("term name")
            if not name.endswith(":"):
                raise line.error("expected ':' after the term name", line.tokens[line.pos - 1][1])
            name = name[:-1]
            if any(t.variable == variable and t.name == name for t in terms):
                raise line.error(f"term {name!r} of {variable} defined twice", line.tokens[2][1])
            column = line.tokens[line.pos][1] if line.peek() else len(body)
            terms.append(_parse_term(variable, name, body[column:], variable in outputs, line))
        elif head == "RANGE":
            line.take("RANGE")
            variable = line.take("output")
            if variable.rstrip(":") not in outputs:
                line.pos -= 1
                raise line.error(f"unknown output; known: {', '.join(outputs)}")
            low = _num(line, "the range's low end")
            high = _num(line, "the range's high end")
            if not low < high:
                raise line.error("RANGE needs low < high", line.tokens[2][1])
            ranges[variable.rstrip(":")] = (low, high)
        else:
            rules.append(_parse_rule(line, len(rules) + 1, inputs, outputs, terms))
    if settings is None:
        raise ValueError("rule text has no '# torchfuzzy FIS inputs=… outputs=…' header line")
    if not rules:
        raise ValueError("rule text holds no rules")
    return settings, terms, ranges, rules


def _num(line: _Line, what: str) -> float:
    token = line.take(what)
    if not re.fullmatch(_NUM, token):
        line.pos -= 1
        raise line.error(f"expected a number for {what}")
    return float(token)


def _parse_term(variable: str, name: str, text: str, is_output: bool, line: _Line) -> Term:
    column = line.line.find(text)
    if call := _MF.fullmatch(text.strip()):
        mf = call["mf"]
        if mf not in MEMBERSHIPS:
            raise line.error(
                f"unknown membership function; valid: {', '.join(MEMBERSHIPS)}", column
            )
        params = {}
        for arg in filter(None, (a.strip() for a in call["args"].split(","))):
            key, eq, value = arg.partition("=")
            arg_col = line.line.find(arg, column)
            if not eq or not re.fullmatch(_NUM, value.strip()):
                raise line.error("expected param=number", arg_col)
            params[key.strip()] = float(value)
        wanted = MEMBERSHIPS[mf].params
        if sorted(params) != sorted(wanted):
            raise line.error(f"{mf} takes parameters {', '.join(wanted)}", column)
        return Term(variable, name, mf, params)
    if not is_output:
        raise line.error("expected 'mf(param=value, …)'", column)
    constant, coefficients = 0.0, {}
    pos = column
    for part in re.split(r"\s\+\s", text):
        col = line.line.find(part.strip(), pos)
        pos = col + len(part.strip())
        token = part.strip()
        coef, star, var = token.partition("*")
        if not re.fullmatch(_NUM, coef.strip()):
            raise line.error("expected 'mf(…)', a number or 'k*input + … + c'", col)
        if star:
            coefficients[var.strip()] = float(coef)
        else:
            constant += float(coef)
    return Term(variable, name, None, {}, constant, coefficients)


def _parse_rule(
    line: _Line, number: int, inputs: list[str], outputs: list[str], terms: list[Term]
) -> FuzzyRule:
    name = f"R{number}"
    if line.peek() and line.peek().endswith(":"):
        name = line.take("rule name")[:-1]
    line.expect("IF")
    defined = {(t.variable, t.name) for t in terms}

    def clause(variables: list[str], kind: str) -> Clause:
        variable = _word(line, kind, set(variables))
        line.expect("IS")
        negated = False
        if (line.peek() or "").upper() == "NOT":
            line.take("NOT")
            negated = True
        term = line.take("term")
        if (variable, term) not in defined:
            line.pos -= 1
            known = ", ".join(sorted(t for v, t in defined if v == variable)) or "none"
            raise line.error(f"{variable} has no term {term!r}; known: {known}")
        return Clause(variable, term, negated)

    antecedents = [clause(inputs, "input")]
    connective = None
    while (line.peek() or "").upper() in ("AND", "OR"):
        word = line.take("connective").upper()
        if connective is not None and word != connective:
            line.pos -= 1
            raise line.error(f"a rule uses one connective; this one already uses {connective}")
        connective = word
        antecedents.append(clause(inputs, "input"))
    if len({c.variable for c in antecedents}) != len(antecedents):
        raise line.error("an input appears twice in one rule", line.tokens[0][1])
    line.expect("THEN")
    consequents = []
    while True:
        consequents.append(clause(outputs, "output"))
        if line.peek() == ",":
            line.take(",")
            continue
        break
    weight = 1.0
    if (line.peek() or "").upper() == "WEIGHT":
        line.take("WEIGHT")
        weight = _num(line, "the weight")
        if not 0 <= weight <= 1:
            line.pos -= 1
            raise line.error("WEIGHT must lie in [0, 1]")
    if line.peek() is not None:
        raise line.error("unexpected text after the rule")
    return FuzzyRule(name, antecedents, connective or "AND", consequents, weight)


class FIS(Function):
    r"""A Mamdani or Sugeno fuzzy inference system over a hand-written rule base, vectorised
    over the batch (no loop over samples).

    Rule firing: clause memberships joined by the T-norm (AND) or S-norm (OR), times the
    rule weight.  Mamdani: each rule's output set cut (``min``) or scaled (``product``) by its
    firing strength, aggregated over rules on ``resolution`` points of the output's RANGE,
    then defuzzified.  Sugeno: :math:`\sum_r w_r f_r(x) / \sum_r w_r` (``wtaver``) or
    :math:`\sum_r w_r f_r(x)` (``wtsum``).

    Where no rule fires at all (every firing strength exactly 0) a Mamdani output is the
    middle of its range and a Sugeno ``wtaver`` output is 0; :meth:`firing_strengths`
    shows when that happens.

    Build it with :meth:`from_text` (syntax in the module docstring).

    Shape:
        ``(*, n_inputs)`` → ``(*, n_outputs)``

    Example:
        >>> fis = FIS.from_text(JOINT_CONTROL_RULES)
        >>> fis(torch.tensor([[0.5, 0.8, 0.3]])).sign()
        tensor([[-1.]])
    """

    def __init__(
        self,
        settings: dict[str, str],
        terms: list[Term],
        ranges: dict[str, tuple[float, float]],
        rules: list[FuzzyRule],
        device=None,
        dtype=None,
    ) -> None:
        self.input_names = settings["inputs"].split(",")
        self.output_names = settings["outputs"].split(",")
        super().__init__(len(self.input_names), len(self.output_names))
        self.type = choose(
            settings.get("type", "mamdani"), {"mamdani": "mamdani", "sugeno": "sugeno"}, "FIS type"
        )
        self.and_name = settings.get("and", "min")
        self.or_name = settings.get("or", "max")
        self.t_norm = choose(self.and_name, T_NORMS, "T-norm (and=)")
        self.s_norm = choose(self.or_name, S_NORMS, "S-norm (or=)")
        defuzz = SUGENO_DEFUZZ if self.type == "sugeno" else MAMDANI_DEFUZZ
        default = defuzz[0]
        self.defuzzification = choose(
            settings.get("defuzzification", default), dict(zip(defuzz, defuzz)), "defuzzification"
        )
        self.implication = choose(settings.get("implication", "min"), IMPLICATIONS, "implication")
        self.aggregation = choose(settings.get("aggregation", "max"), AGGREGATIONS, "aggregation")
        self.resolution = int(settings.get("resolution", 1001))
        try:
            self.default = float(settings.get("default", "nan"))
        except ValueError:
            raise ValueError(
                f"default= must be a number or nan, got {settings['default']!r}"
            ) from None
        self._warned = False
        self.settings, self.terms, self.ranges, self.rule_list = settings, terms, ranges, rules
        kw = {"device": device, "dtype": dtype or torch.get_default_dtype()}

        input_terms = [t for t in terms if t.variable in self.input_names]
        output_terms = [t for t in terms if t.variable in self.output_names]
        in_id = {(t.variable, t.name): i for i, t in enumerate(input_terms)}
        out_id = {(t.variable, t.name): i for i, t in enumerate(output_terms)}
        self._input_terms, self._output_terms = input_terms, output_terms
        self._kinds = sorted({t.mf for t in input_terms})
        for kind in self._kinds:  # one parameter matrix per membership kind
            group = [t for t in input_terms if t.mf == kind]
            params = [[t.params[p] for p in MEMBERSHIPS[kind].params] for t in group]
            self.register_buffer(f"_in_{kind}", torch.tensor(params, **kw))  # (k, P)
            self.register_buffer(
                f"_in_{kind}_input",
                torch.tensor([self.input_names.index(t.variable) for t in group], device=device),
            )
            self.register_buffer(
                f"_in_{kind}_id",
                torch.tensor([in_id[(t.variable, t.name)] for t in group], device=device),
            )

        n_rules = len(rules)
        antecedent = torch.full((n_rules, self.in_features), -1, dtype=torch.long)
        negated = torch.zeros(n_rules, self.in_features, dtype=torch.bool)
        consequent = torch.full((n_rules, self.out_features), -1, dtype=torch.long)
        negated_out = torch.zeros(n_rules, self.out_features, dtype=torch.bool)
        for r, rule in enumerate(rules):
            for c in rule.antecedents:
                d = self.input_names.index(c.variable)
                antecedent[r, d] = in_id[(c.variable, c.term)]
                negated[r, d] = c.negated
            for c in rule.consequents:
                o = self.output_names.index(c.variable)
                consequent[r, o] = out_id[(c.variable, c.term)]
                negated_out[r, o] = c.negated
        if self.type == "sugeno" and bool(negated_out.any()):
            raise ValueError("Sugeno consequents cannot be negated (IS NOT)")
        self.register_buffer("antecedent", antecedent.to(device))
        self.register_buffer("negated", negated.to(device))
        self.register_buffer("consequent", consequent.to(device))
        self.register_buffer("negated_out", negated_out.to(device))
        self.register_buffer(
            "is_or", torch.tensor([r.connective == "OR" for r in rules], device=device)
        )
        self.register_buffer("weights", torch.tensor([r.weight for r in rules], **kw))

        if self.type == "mamdani":
            if any(t.mf is None for t in output_terms):
                raise ValueError("Mamdani output terms must be membership functions")
            missing = [o for o in self.output_names if o not in ranges]
            if missing:
                raise ValueError(f"Mamdani outputs need a RANGE line: missing for {missing}")
            universe = torch.stack(
                [torch.linspace(*ranges[o], self.resolution, **kw) for o in self.output_names]
            )  # (O, U)
            shapes = torch.stack(
                [
                    MEMBERSHIPS[t.mf](
                        universe[self.output_names.index(t.variable)],
                        *[torch.tensor(t.params[p], **kw) for p in MEMBERSHIPS[t.mf].params],
                    )
                    for t in output_terms
                ]
            )  # (K_out, U)
            self.register_buffer("universe", universe)
            self.register_buffer("output_shapes", shapes)
        else:
            if any(t.mf is not None for t in output_terms):
                raise ValueError("Sugeno output terms must be constants or linear equations")
            linear = torch.zeros(len(output_terms), self.in_features + 1, **kw)
            for k, t in enumerate(output_terms):
                for name, value in t.coefficients.items():
                    if name not in self.input_names:
                        raise ValueError(
                            f"term {t.name} of {t.variable} uses unknown input {name!r}"
                        )
                    linear[k, self.input_names.index(name)] = value
                linear[k, -1] = t.constant
            self.register_buffer("output_linear", linear)  # (K_out, D+1)

    @classmethod
    def from_text(cls, text: str, device=None, dtype=None) -> FIS:
        return cls(*parse_fis_text(text), device=device, dtype=dtype)

    def memberships(self, x: Tensor) -> Tensor:
        """``(N, D)`` → ``(N, K)``: the membership of each sample in every input term."""
        mu = x.new_zeros(x.shape[0], len(self._input_terms))
        for kind in self._kinds:
            params = getattr(self, f"_in_{kind}")  # (k, P)
            columns = x[:, getattr(self, f"_in_{kind}_input")]  # (N, k)
            mu[:, getattr(self, f"_in_{kind}_id")] = MEMBERSHIPS[kind](columns, *params.T)
        return mu

    def firing_strengths(self, x: Tensor) -> Tensor:
        """``(*, D)`` → ``(*, R)`` weighted firing strength of every rule."""
        x = self.check_input(x)
        flat = self._firing(x.reshape(-1, self.in_features))
        return flat.reshape(*x.shape[:-1], len(self.rule_list))

    def _firing(self, x: Tensor) -> Tensor:
        mu = self.memberships(x)[:, self.antecedent.clamp_min(0)]  # (N, R, D)
        mu = torch.where(self.negated, 1.0 - mu, mu)
        unused = self.antecedent < 0
        conj = self.t_norm(torch.where(unused, 1.0, mu), -1)  # (N, R)
        disj = self.s_norm(torch.where(unused, 0.0, mu), -1)
        return torch.where(self.is_or, disj, conj) * self.weights

    def forward_flat(self, x: Tensor) -> Tensor:
        w = self._firing(x)  # (N, R)
        if self.type == "sugeno":
            out = self._sugeno(x, w)
        else:
            out = torch.stack([self._mamdani(w, o) for o in range(self.out_features)], -1)
        fired = torch.stack([(torch.where(self.consequent[:, o] >= 0, w, 0.0) > 0).any(-1)
                             for o in range(self.out_features)], -1)  # fmt: skip
        if not bool(fired.all()):
            if not self._warned and math.isnan(self.default):
                self._warned = True
                warnings.warn(
                    f"no rule fired for {int((~fired).any(-1).sum())} of {x.shape[0]} inputs: "
                    "their output is default=nan (give the header default=<number> to choose)",
                    RuntimeWarning,
                    stacklevel=3,
                )
            out = torch.where(fired, out, self.default)
        return out

    def _sugeno(self, x: Tensor, w: Tensor) -> Tensor:
        augmented = torch.cat([x, torch.ones_like(x[:, :1])], 1)  # (N, D+1)
        values = augmented @ self.output_linear.T  # (N, K_out)
        outputs = []
        for o in range(self.out_features):
            used = self.consequent[:, o] >= 0  # (R,)
            f = values[:, self.consequent[:, o].clamp_min(0)]  # (N, R)
            wo = torch.where(used, w, 0.0)
            total = (wo * f).sum(-1)
            if self.defuzzification == "wtaver":
                norm = wo.sum(-1)
                total = torch.where(norm > 0, total / torch.where(norm > 0, norm, 1.0), 0.0)
            outputs.append(total)
        return torch.stack(outputs, -1)

    def _mamdani(self, w: Tensor, o: int) -> Tensor:
        index = self.consequent[:, o]
        shapes = self.output_shapes[index.clamp_min(0)]  # (R, U)
        shapes = torch.where(self.negated_out[:, o, None], 1.0 - shapes, shapes)
        shapes = torch.where((index >= 0)[:, None], shapes, 0.0)
        cut = self.implication(w[:, :, None], shapes[None])  # (N, R, U)
        aggregated = self.aggregation(cut)  # (N, U)
        return defuzzify(aggregated, self.universe[o], self.defuzzification)

    def extra_repr(self) -> str:
        return (
            f"type={self.type!r}, inputs={self.input_names}, outputs={self.output_names}, "
            f"rules={len(self.rule_list)}, defuzzification={self.defuzzification!r}"
        )


def defuzzify(mu: Tensor, universe: Tensor, method: str = "centroid") -> Tensor:
    """Crisp value of fuzzy sets ``mu`` ``(N, U)`` sampled on ``universe`` ``(U,)``.

    ``centroid`` (centre of area, the trapezoid rule on the uniform ``universe``: the end
    points weigh half), ``bisector`` (the point splitting the area in half),
    ``mom``/``som``/``lom`` (mean, smallest, largest of the maxima).  An empty set (all 0)
    gives the middle of the universe (:class:`FIS` replaces it by its ``default``).
    """
    choose(method, dict.fromkeys(MAMDANI_DEFUZZ), "defuzzification")
    middle = (universe[0] + universe[-1]) / 2
    area = mu.sum(-1)
    empty = area <= 0
    if method == "centroid":
        weight = torch.ones_like(universe)
        weight[0] = weight[-1] = 0.5  # the trapezoid rule
        trapezoid = mu * weight
        total = trapezoid.sum(-1)
        value = (trapezoid * universe).sum(-1) / torch.where(total > 0, total, 1.0)
    elif method == "bisector":
        cumulative = mu.cumsum(-1)
        index = torch.searchsorted(cumulative, (area / 2)[:, None]).clamp_max(len(universe) - 1)
        value = universe[index[:, 0]]
    else:
        at_max = mu >= mu.amax(-1, keepdim=True)  # (N, U)
        if method == "mom":
            value = (at_max * universe).sum(-1) / at_max.sum(-1)
        elif method == "som":
            value = torch.where(at_max, universe, torch.inf).amin(-1)
        else:
            value = torch.where(at_max, universe, -torch.inf).amax(-1)
    return torch.where(empty, middle, value)
