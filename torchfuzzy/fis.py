"""Hand-written fuzzy rule bases: Mamdani and Sugeno inference (thesis §2.3.2, Table 8.2).

The system is built from rule text (:meth:`FIS.from_text`; the syntax, and the records the
text is read into, are :mod:`torchfuzzy.fis_text`'s) or pyfuzzylite's FLL
(:meth:`FIS.from_fll`, :mod:`torchfuzzy.fll`), and writes itself back to either
(:meth:`FIS.to_text`, :meth:`FIS.to_fll`)::

    # torchfuzzy FIS type=mamdani inputs=tip_angle,tip_radius outputs=command
    TERM tip_angle negative: sigmoid(a=-12, c=0)
    TERM tip_angle positive: sigmoid(a=12, c=0)
    RANGE command: -2 2
    TERM command minus: triangular(a=-2, b=-1, c=0)
    TERM command plus: triangular(a=0, b=1, c=2)
    R1: IF tip_angle IS negative THEN command IS minus
    R2: IF tip_angle IS positive THEN command IS plus
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from torchfuzzy._validation import check_finite, check_size, choose, is_traced
from torchfuzzy.fis_text import (
    INTEGRATIONS,
    KEYWORDS,
    MAMDANI_DEFUZZ,
    SUGENO_DEFUZZ,
    Clause,
    Connective,
    FISDefinition,
    FuzzyRule,
    Range,
    Term,
    format_expression,
    format_linear,
    format_number,
    is_variable_name,
    parse_fis_text,
)
from torchfuzzy.function import Function
from torchfuzzy.membership import HEDGES, MEMBERSHIPS, S_PAIRS, T_PAIRS, fold
from torchfuzzy.rules import (
    header_kind,
    register_rule_model,
    round_trip_digits,
)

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


# the most points a Mamdani output's universe may have: a forward holds
# (batch, rules, resolution) memberships, and beyond this the quadrature error is far below
# float32's rounding
MAX_RESOLUTION = 100_000


def _names(names: Sequence[str], what: str) -> list[str]:
    """Variable names: a non-empty sequence of distinct identifiers that are not keywords."""
    if isinstance(names, str) or not isinstance(names, Sequence) or not names:
        raise TypeError(f"{what} must be a non-empty list of names, got {names!r}")
    for name in names:
        if not isinstance(name, str) or not is_variable_name(name):
            keyword = isinstance(name, str) and name.upper() in KEYWORDS
            reason = "is a keyword" if keyword else "must be an identifier"
            raise ValueError(f"{what}: variable name {name!r} {reason}")
    if len(set(names)) != len(names):
        raise ValueError(f"{what} name a variable twice: {list(names)}")
    return list(names)


# --------------------------------------------------------------------------- the system
@register_rule_model("FIS", reader="from_text")
class FIS(Function):
    r"""A Mamdani or Sugeno fuzzy inference system over a hand-written rule base, vectorised
    over the batch (no loop over samples).

    Rule firing: each rule's antecedent evaluated as written (clause memberships through
    their hedges, joined by the T-norm for AND and the S-norm for OR), times the rule weight.
    Mamdani: each rule's output set cut by the implication T-norm at its firing strength,
    aggregated over rules by the aggregation S-norm on ``resolution`` points of the output's
    RANGE, then defuzzified.  Sugeno: :math:`\sum_r w_r f_r(x) / \sum_r w_r` (``wtaver``) or
    :math:`\sum_r w_r f_r(x)` (``wtsum``).  Where no rule concluding an output fires, that
    output is the header's ``default``.

    Build it from rule text (:meth:`from_text`, syntax in :mod:`torchfuzzy.fis_text`), from
    FLL (:meth:`from_fll`), or directly from the records the parsers produce
    (:class:`~torchfuzzy.fis_text.Term`, :class:`~torchfuzzy.fis_text.FuzzyRule`,
    :class:`~torchfuzzy.fis_text.Range`): ``inputs`` and ``outputs`` name the variables;
    the keyword settings are the rule-text header's (``conjunction`` and ``disjunction`` are
    its ``and=`` and ``or=``; ``defuzzification`` defaults to ``centroid`` for Mamdani and
    ``wtaver`` for Sugeno; ``resolution`` is at most :data:`MAX_RESOLUTION`).
    With ``trainable=True`` the membership parameters (and a Sugeno system's linear
    consequents) are :class:`~torch.nn.Parameter`\ s, so a hand-written rule base can be tuned
    by gradient descent and printed back with :meth:`to_text`; otherwise they are buffers.
    Training may move a triangle's feet past its peak: the membership then stays finite, but
    :meth:`to_text` writes the parameters as they are and :meth:`from_text` refuses them.

    Shape:
        ``(*, n_inputs)`` → ``(*, n_outputs)``

    Example:
        >>> fis = FIS.from_text(JOINT_CONTROL_RULES)
        >>> fis(torch.tensor([[0.5, 0.8, 0.3]])).sign()
        tensor([[-1.]])
        >>> from torchfuzzy.fis_text import Clause, FuzzyRule, Term
        >>> terms = [Term("x", "low", "gaussian", {"c": 0.0, "sigma": 1.0}),
        ...          Term("y", "one", None, constant=1.0)]
        >>> rule = FuzzyRule("R1", Clause("x", "low"), [Clause("y", "one")])
        >>> FIS(["x"], ["y"], terms, [rule], type="sugeno")(torch.tensor([[0.3]]))
        tensor([[1.]])
    """

    def __init__(
        self,
        inputs: Sequence[str],
        outputs: Sequence[str],
        terms: Sequence[Term],
        rules: Sequence[FuzzyRule],
        ranges: Mapping[str, Range] | None = None,
        *,
        type: str = "mamdani",
        conjunction: str = "min",
        disjunction: str = "max",
        implication: str = "min",
        aggregation: str = "max",
        defuzzification: str | None = None,
        integration: str = "trapezoid",
        resolution: int = 1001,
        default: float = math.nan,
        device=None,
        dtype=None,
        trainable: bool = False,
    ) -> None:
        self.input_names, self.output_names = _names(inputs, "inputs"), _names(outputs, "outputs")
        if set(self.input_names) & set(self.output_names):
            raise ValueError("a variable is named both as an input and as an output")
        super().__init__(len(self.input_names), len(self.output_names))
        self.type = type
        choose(self.type, dict.fromkeys(("mamdani", "sugeno")), "FIS type")
        self.and_name, self.or_name = conjunction, disjunction
        # names only on the instance (the functions are looked up when used), so that a
        # FIS pickles: torch.save(fis), spawn multiprocessing
        choose(self.and_name, T_PAIRS, "T-norm (conjunction, and=)")
        choose(self.or_name, S_PAIRS, "S-norm (disjunction, or=)")
        defuzz = SUGENO_DEFUZZ if self.type == "sugeno" else MAMDANI_DEFUZZ
        self.defuzzification = defuzzification or defuzz[0]
        choose(self.defuzzification, dict.fromkeys(defuzz), f"{self.type} defuzzification")
        self.implication_name = implication
        choose(self.implication_name, T_PAIRS, "implication")
        self.aggregation_name = aggregation
        if self.aggregation_name == "sum":
            raise ValueError(
                "aggregation=sum is ambiguous: write bounded_sum for min(1, Σ) (what 'sum' "
                "meant before) or unbounded_sum for Σ"
            )
        choose(self.aggregation_name, S_PAIRS, "aggregation")
        self.integration = integration
        choose(self.integration, dict.fromkeys(INTEGRATIONS), "integration")
        self.resolution = check_size(resolution, "resolution", minimum=2)
        if self.resolution > MAX_RESOLUTION:
            # a forward holds (batch, rules, resolution) memberships: refuse before allocating
            raise ValueError(
                f"resolution must be at most {MAX_RESOLUTION} points, got {self.resolution}"
            )
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"default must be a number (or nan), got {default!r}")
        self.default = float(default)
        ranges = {} if ranges is None else ranges
        self._warned = False
        self.trainable = bool(trainable)
        self.ranges, self.rule_list = dict(ranges), list(rules)
        terms, rules = list(terms), self.rule_list
        kw = {"device": device, "dtype": dtype or torch.get_default_dtype()}
        for variable in ranges:
            if variable not in self.input_names + self.output_names:
                raise ValueError(f"RANGE for unknown variable {variable!r}")

        self._input_terms = [t for t in terms if t.variable in self.input_names]
        self._output_terms = [t for t in terms if t.variable in self.output_names]
        self._in_id = {(t.variable, t.name): i for i, t in enumerate(self._input_terms)}
        self._out_id = {(t.variable, t.name): i for i, t in enumerate(self._output_terms)}
        for term in self._input_terms:
            if term.mf is None:
                raise ValueError(
                    f"input term {term.name} of {term.variable} needs a membership function"
                )
        self._kinds = self._register_terms("in", self._input_terms, self.input_names, kw)

        for rule in rules:
            for c in rule.clauses():
                if (c.variable, c.term) not in self._in_id:
                    raise ValueError(f"rule {rule.name}: input {c.variable} has no term {c.term!r}")
                for hedge in c.hedges:
                    choose(hedge, HEDGES, "hedge")
            for c in rule.consequents:
                if (c.variable, c.term) not in self._out_id:
                    raise ValueError(
                        f"rule {rule.name}: output {c.variable} has no term {c.term!r}"
                    )
                for hedge in c.hedges:
                    choose(hedge, HEDGES, "hedge")
            if not 0 <= rule.weight <= 1:
                raise ValueError(f"rule {rule.name}: weight must lie in [0, 1], got {rule.weight}")
        concludes = torch.zeros(len(rules), self.out_features, dtype=torch.bool)
        conclusion = torch.zeros(len(rules), self.out_features, dtype=torch.long)
        self._hedges = [[() for _ in self.output_names] for _ in rules]  # (R, O)
        for r, rule in enumerate(rules):
            for c in rule.consequents:
                o = self.output_names.index(c.variable)
                concludes[r, o] = True
                conclusion[r, o] = self._out_id[(c.variable, c.term)]
                self._hedges[r][o] = c.hedges
        self.register_buffer("concludes", concludes.to(device))  # (R, O): rule r concludes o
        self.register_buffer("conclusion", conclusion.to(device))  # (R, O): with this term
        self.register_buffer("weights", torch.tensor([r.weight for r in rules], **kw))
        low = [ranges[v].low if v in ranges else -math.inf for v in self.input_names]
        high = [ranges[v].high if v in ranges else math.inf for v in self.input_names]
        self.register_buffer("input_low", torch.tensor(low, **kw))
        self.register_buffer("input_high", torch.tensor(high, **kw))
        self.register_buffer(
            "input_clip",
            torch.tensor([v in ranges and ranges[v].clip for v in self.input_names], device=device),
        )

        if self.type == "mamdani":
            if any(t.mf is None for t in self._output_terms):
                raise ValueError("Mamdani output terms must be membership functions")
            missing = [o for o in self.output_names if o not in ranges]
            if missing:
                raise ValueError(f"Mamdani outputs need a RANGE line: missing for {missing}")
            endless = [
                o
                for o in self.output_names
                if not (math.isfinite(ranges[o].low) and math.isfinite(ranges[o].high))
            ]
            if endless:  # fmt: skip
                raise ValueError(
                    f"a Mamdani output is defuzzified on points of its RANGE, which must be "
                    f"finite: {endless}"
                )
            self._out_kinds = self._register_terms("out", self._output_terms, self.output_names, kw)
            universe = torch.stack([self._universe(ranges[o], kw) for o in self.output_names])
            self.register_buffer("universe", universe)  # (O, U)
        else:
            if any(t.mf is not None for t in self._output_terms):
                raise ValueError("Sugeno output terms must be constants or linear equations")
            if any(c.hedges for r in rules for c in r.consequents):
                raise ValueError("Sugeno consequents cannot carry hedges (IS NOT, IS very …)")
            linear = torch.zeros(len(self._output_terms), self.in_features + 1, **kw)
            for k, t in enumerate(self._output_terms):
                for name, value in t.coefficients.items():
                    if name not in self.input_names:
                        raise ValueError(
                            f"term {t.name} of {t.variable} uses unknown input {name!r}"
                        )
                    linear[k, self.input_names.index(name)] = value
                linear[k, -1] = t.constant
            self._store("output_linear", linear)  # (K_out, D+1)
        out_low = [
            ranges[v].low if v in ranges and ranges[v].clip else -math.inf
            for v in self.output_names
        ]
        out_high = [
            ranges[v].high if v in ranges and ranges[v].clip else math.inf
            for v in self.output_names
        ]
        self.register_buffer("output_low", torch.tensor(out_low, **kw))
        self.register_buffer("output_high", torch.tensor(out_high, **kw))

    def _store(self, name: str, value: Tensor) -> None:
        if self.trainable:
            self.register_parameter(name, nn.Parameter(value))
        else:
            self.register_buffer(name, value)

    def _register_terms(self, side: str, terms: list[Term], names: list[str], kw) -> list[str]:
        """One parameter matrix ``(k, P)`` per membership kind, with the variable and the
        term's position of each row."""
        kinds = sorted({t.mf for t in terms})
        ids = {(t.variable, t.name): i for i, t in enumerate(terms)}
        for kind in kinds:
            group = [t for t in terms if t.mf == kind]
            params = [[t.params[p] for p in MEMBERSHIPS[kind].params] for t in group]
            self._store(f"_{side}_{kind}", torch.tensor(params, **kw))
            self.register_buffer(
                f"_{side}_{kind}_variable",
                torch.tensor([names.index(t.variable) for t in group], device=kw["device"]),
            )
            self.register_buffer(
                f"_{side}_{kind}_id",
                torch.tensor([ids[(t.variable, t.name)] for t in group], device=kw["device"]),
            )
        return kinds

    def _universe(self, span: Range, kw) -> Tensor:
        if self.integration == "trapezoid":
            return torch.linspace(span.low, span.high, self.resolution, **kw)
        step = (span.high - span.low) / self.resolution
        return span.low + (torch.arange(self.resolution, **kw) + 0.5) * step

    @classmethod
    def from_text(cls, text: str, device=None, dtype=None, trainable: bool = False) -> FIS:
        """A system from rule text: a ``# torchfuzzy FIS`` rule base, or the rule text of a
        model that is a Sugeno system (``GaussianFFN``, ``ANFIS``: read with
        :func:`~torchfuzzy.from_rules_text` and turned into one with its ``to_fis()``)."""
        kind = header_kind(text)
        if kind is not None and kind != "FIS":
            from torchfuzzy.rules import from_rules_text, parse_rules_text

            model = from_rules_text(text, device=device, dtype=dtype)
            if not hasattr(model, "to_fis"):
                raise ValueError(
                    f"a {kind} rule base is not a fuzzy inference system; FIS reads its own "
                    "rule text and that of GaussianFFN and ANFIS"
                )
            header = parse_rules_text(text).settings
            names = [header[k].split(",") if k in header else None for k in ("inputs", "outputs")]
            fis = model.to_fis(*names)
            return cls.from_text(fis.to_text(), device, dtype, trainable) if trainable else fis
        return cls._build(parse_fis_text(text), device, dtype, trainable)

    def rules_text(self) -> str:
        """The rule base as text (:meth:`to_text`); :func:`~torchfuzzy.from_rules_text`
        reads it back, as it reads every model's."""
        return self.to_text()

    @classmethod
    def from_fll(cls, text: str, device=None, dtype=None, trainable: bool = False) -> FIS:
        """Build a system from pyfuzzylite's FLL text (see :mod:`torchfuzzy.fll`)."""
        from torchfuzzy.fll import parse_fll

        return cls._build(parse_fll(text), device, dtype, trainable)

    @classmethod
    def _build(cls, d: FISDefinition, device, dtype, trainable: bool) -> FIS:
        return cls(
            d.inputs, d.outputs, d.terms, d.rules, d.ranges, **d.options,
            device=device, dtype=dtype, trainable=trainable,
        )  # fmt: skip

    def to_fll(self, name: str = "torchfuzzy") -> str:
        """This system in pyfuzzylite's FLL format (see :mod:`torchfuzzy.fll`)."""
        from torchfuzzy.fll import format_fll

        return format_fll(self, name)

    # ------------------------------------------------------------------- the terms now
    def _current_terms(self, side: str) -> list[Term]:
        """The terms with their parameters as they are now (after training)."""
        terms = self._input_terms if side == "in" else self._output_terms
        current = [
            Term(t.variable, t.name, t.mf, dict(t.params), t.constant, dict(t.coefficients))
            for t in terms
        ]
        for kind in self._kinds if side == "in" else getattr(self, "_out_kinds", []):
            values = getattr(self, f"_{side}_{kind}").detach().double().cpu().tolist()
            for row, index in zip(values, getattr(self, f"_{side}_{kind}_id").tolist()):
                current[index].params = dict(zip(MEMBERSHIPS[kind].params, row))
        if side == "out" and self.type == "sugeno":
            table = self.output_linear.detach().double().cpu().tolist()
            for term, row in zip(current, table):
                term.coefficients = {n: c for n, c in zip(self.input_names, row[:-1]) if c}
                term.constant = row[-1]
        return current

    def to_text(self, digits: int | None = None) -> str:
        """The system as rule text that :meth:`from_text` reads back into the same outputs.
        Numbers are written with enough digits to reproduce the module's dtype exactly
        (``digits`` chooses fewer, for reading)."""
        digits = digits or round_trip_digits(self.dtype)
        num = lambda v: format_number(v, digits)  # noqa: E731
        header = {
            "type": self.type,
            "inputs": ",".join(self.input_names),
            "outputs": ",".join(self.output_names),
            "and": self.and_name,
            "or": self.or_name,
        }
        if self.type == "mamdani":
            header.update(
                implication=self.implication_name,
                aggregation=self.aggregation_name,
                resolution=str(self.resolution),
                integration=self.integration,
            )
        header.update(defuzzification=self.defuzzification, default=num(self.default))
        lines = ["# torchfuzzy FIS " + " ".join(f"{k}={v}" for k, v in header.items())]
        for variable in self.input_names + self.output_names:
            if variable in self.ranges:
                span = self.ranges[variable]
                policy = " clip" if span.clip else ""
                lines.append(f"RANGE {variable}: {num(span.low)} {num(span.high)}{policy}")
        for term in self._current_terms("in") + self._current_terms("out"):
            if term.mf is None:
                body = format_linear(term.constant, term.coefficients, digits)
            else:
                body = (
                    f"{term.mf}(" + ", ".join(f"{k}={num(v)}" for k, v in term.params.items()) + ")"
                )
            lines.append(f"TERM {term.variable} {term.name}: {body}")
        for rule in self.rule_list:
            consequents = ", ".join(format_expression(c) for c in rule.consequents)
            weight = f" WEIGHT {num(rule.weight)}" if rule.weight != 1 else ""
            lines.append(
                f"{rule.name}: IF {format_expression(rule.antecedent)} THEN {consequents}{weight}"
            )
        return "\n".join(lines) + "\n"

    # ------------------------------------------------------------------- inference
    def _memberships(self, side: str, kinds: list[str], points: Tensor, batched: bool) -> Tensor:
        """Every term of one side, kind by kind, in the terms' order: ``(N, K)`` for a batch
        ``points`` ``(N, D)`` (``batched``), or ``(K, U)`` on each variable's universe
        ``points`` ``(V, U)``."""
        values, ids = [], []
        for kind in kinds:
            params = getattr(self, f"_{side}_{kind}")  # (k, P)
            variable = getattr(self, f"_{side}_{kind}_variable")
            if batched:
                values.append(MEMBERSHIPS[kind](points[:, variable], *params.T))  # (N, k)
            else:
                values.append(MEMBERSHIPS[kind](points[variable], *params.T[:, :, None]))
            ids.append(getattr(self, f"_{side}_{kind}_id"))
        order = torch.cat(ids).argsort()
        return torch.cat(values, 1)[:, order] if batched else torch.cat(values, 0)[order]

    def memberships(self, x: Tensor) -> Tensor:
        """``(N, D)`` → ``(N, K)``: the membership of each sample in every input term (after
        each input's range policy)."""
        return self._memberships("in", self._kinds, self._within_ranges(x), batched=True)

    def _within_ranges(self, x: Tensor) -> Tensor:
        return torch.where(self.input_clip, torch.clamp(x, self.input_low, self.input_high), x)

    def firing_strengths(self, x: Tensor) -> Tensor:
        """``(*, D)`` → ``(*, R)`` weighted firing strength of every rule."""
        x = self.check_input(x)
        flat = self._firing(self._within_ranges(x.reshape(-1, self.in_features)))
        return flat.reshape(*x.shape[:-1], len(self.rule_list))

    def _firing(self, x: Tensor) -> Tensor:
        """Firing strengths of inputs already within their ranges' policy."""
        mu = self._memberships("in", self._kinds, x, batched=True)  # (N, K)
        strengths = [self._degree(rule.antecedent, mu) for rule in self.rule_list]
        return torch.stack(strengths, -1) * self.weights  # (N, R)

    def _degree(self, node: Clause | Connective, mu: Tensor) -> Tensor:
        if isinstance(node, Clause):
            return _hedged(mu[:, self._in_id[(node.variable, node.term)]], node.hedges)
        pair = T_PAIRS[self.and_name] if node.operator == "AND" else S_PAIRS[self.or_name]
        return functools.reduce(pair, [self._degree(operand, mu) for operand in node.operands])

    def forward_flat(self, x: Tensor) -> Tensor:
        if not is_traced(x):  # a NaN input would fire every rule to NaN, silently
            check_finite(x, "x")
        x = self._within_ranges(x)  # once: the memberships and linear outputs both see it
        w = self._firing(x)  # (N, R)
        if self.type == "sugeno":
            out = self._sugeno(x, w)
            defined = ((w[:, :, None] > 0) & self.concludes).any(1)  # (N, O): a rule fired
        else:
            out, defined = self._mamdani(w)  # defined: the aggregated set is not empty
        out = torch.clamp(out, self.output_low, self.output_high)
        if not bool(defined.all()):
            if not self._warned and math.isnan(self.default):
                self._warned = True
                warnings.warn(
                    f"no rule fired for {int((~defined).any(-1).sum())} of {x.shape[0]} inputs "
                    "(or the output sets they cut are empty): their output is default=nan "
                    "(give the header default=<number> to choose)",
                    RuntimeWarning,
                    stacklevel=3,
                )
            out = torch.where(defined, out, self.default)
        return out

    def _sugeno(self, x: Tensor, w: Tensor) -> Tensor:
        augmented = torch.cat([x, torch.ones_like(x[:, :1])], 1)  # (N, D+1)
        values = augmented @ self.output_linear.T  # (N, K_out)
        outputs = []
        for o in range(self.out_features):
            wo = torch.where(self.concludes[:, o], w, 0.0)
            total = (wo * values[:, self.conclusion[:, o]]).sum(-1)
            if self.defuzzification == "wtaver":
                norm = wo.sum(-1)
                total = torch.where(norm > 0, total / torch.where(norm > 0, norm, 1.0), 0.0)
            outputs.append(total)
        return torch.stack(outputs, -1)

    def output_sets(self) -> Tensor:
        """``(K_out, U)``: every Mamdani output term on its output's universe."""
        return self._memberships("out", self._out_kinds, self.universe, batched=False)

    def _mamdani(self, w: Tensor) -> tuple[Tensor, Tensor]:
        """The defuzzified outputs ``(N, O)`` and where their aggregated sets are not empty
        (where no rule fires they are empty; a drastic implication can empty them too)."""
        sets = self.output_sets()
        outputs, defined = [], []
        for o in range(self.out_features):
            shapes = sets[self.conclusion[:, o]]  # (R, U)
            if any(hedges[o] for hedges in self._hedges):
                shapes = torch.stack(
                    [_hedged(shape, hedges[o]) for shape, hedges in zip(shapes, self._hedges)]
                )
            shapes = torch.where(self.concludes[:, o, None], shapes, 0.0)
            cut = T_PAIRS[self.implication_name](w[:, :, None], shapes[None])  # (N, R, U)
            # folded rule by rule, as pyfuzzylite does: the maxima that mom/som/lom and the
            # bisector look for then agree to the last bit
            aggregated = fold(S_PAIRS[self.aggregation_name])(cut, 1)  # (N, U)
            outputs.append(
                defuzzify(aggregated, self.universe[o], self.defuzzification, self.integration)
            )
            defined.append((aggregated > 0).any(-1))
        return torch.stack(outputs, -1), torch.stack(defined, -1)

    def extra_repr(self) -> str:
        return (
            f"type={self.type!r}, inputs={self.input_names}, outputs={self.output_names}, "
            f"rules={len(self.rule_list)}, defuzzification={self.defuzzification!r}"
            + (", trainable=True" if self.trainable else "")
        )


def _hedged(mu: Tensor, hedges: tuple[str, ...]) -> Tensor:
    for hedge in reversed(hedges):
        mu = HEDGES[hedge](mu)
    return mu


def defuzzify(
    mu: Tensor, universe: Tensor, method: str = "centroid", integration: str = "trapezoid"
) -> Tensor:
    """Crisp value of fuzzy sets ``mu`` ``(N, U)`` sampled on ``universe`` ``(U,)``.

    ``centroid`` (centre of area), ``bisector`` (the point where the area to its left is
    closest to half the whole; ties averaged), ``mom``/``som``/``lom`` (mean, smallest, largest
    of the maxima).  ``integration``: ``"trapezoid"`` (``universe`` runs from end to end and
    the end points weigh half) or ``"midpoint"`` (``universe`` is the midpoints of equal
    intervals, every point weighing the same: pyfuzzylite's rule).  An empty set (all 0)
    gives the middle of the universe (:class:`FIS` replaces it by its ``default``).
    """
    choose(method, dict.fromkeys(MAMDANI_DEFUZZ), "defuzzification")
    choose(integration, dict.fromkeys(INTEGRATIONS), "integration")
    middle = (universe[0] + universe[-1]) / 2
    weight = torch.ones_like(universe)
    if integration == "trapezoid":
        weight[0] = weight[-1] = 0.5
    area = mu * weight
    total = area.sum(-1)
    empty = total <= 0
    if method == "centroid":
        value = (area * universe).sum(-1) / torch.where(empty, 1.0, total)
    elif method == "bisector":
        cumulative = area.cumsum(-1)
        share = cumulative / torch.where(empty, 1.0, cumulative[:, -1])[:, None]
        gap = (share - 0.5).abs()
        closest = (gap == gap.amin(-1, keepdim=True)).to(universe.dtype)
        value = (closest * universe).sum(-1) / closest.sum(-1)
    else:
        at_max = mu >= mu.amax(-1, keepdim=True)  # (N, U)
        if method == "mom":
            value = (at_max * universe).sum(-1) / at_max.sum(-1)
        elif method == "som":
            value = torch.where(at_max, universe, torch.inf).amin(-1)
        else:
            value = torch.where(at_max, universe, -torch.inf).amax(-1)
    return torch.where(empty, middle, value)


def sugeno_fis(
    input_names: list[str],
    output_names: list[str],
    input_terms: list[list[tuple[str, str, dict[str, float]]]],
    rule_terms: Tensor,
    constants: Tensor,
    coefficients: Tensor | None = None,
    conjunction: str = "product",
    dtype=None,
) -> FIS:
    """A Sugeno system (weighted average, one rule per row) from a learnt model's tensors:
    ``input_terms[d]`` lists input ``d``'s terms as ``(name, mf, params)``, ``rule_terms``
    ``(R, D)`` the term of each input in each rule, ``constants`` ``(R, O)`` and
    ``coefficients`` ``(R, O, D)`` (first order) the rules' consequents.  The models'
    ``to_fis()`` methods build on it."""
    terms = [
        Term(variable, name, mf, params)
        for variable, row in zip(input_names, input_terms)
        for name, mf, params in row
    ]
    rules = []
    constants = constants.detach().double().cpu()
    slopes = None if coefficients is None else coefficients.detach().double().cpu()
    for r, row in enumerate(rule_terms.tolist()):
        clauses = [
            Clause(v, input_terms[d][k][0]) for d, (v, k) in enumerate(zip(input_names, row))
        ]
        antecedent = clauses[0] if len(clauses) == 1 else Connective("AND", clauses)
        consequents = []
        for o, output in enumerate(output_names):
            coefs = {} if slopes is None else dict(zip(input_names, slopes[r, o].tolist()))
            terms.append(Term(output, f"r{r + 1}", None, {}, float(constants[r, o]), coefs))
            consequents.append(Clause(output, f"r{r + 1}"))
        rules.append(FuzzyRule(f"R{r + 1}", antecedent, consequents))
    return FIS(
        input_names, output_names, terms, rules, type="sugeno", conjunction=conjunction,
        defuzzification="wtaver", dtype=dtype,
    )  # fmt: skip
