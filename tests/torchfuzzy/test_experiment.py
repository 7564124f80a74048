import sys
from dataclasses import dataclass, field

from torchfuzzy.experiment import parse


@dataclass
class _Args:
    device: str = field(default="cpu", metadata={"help": "torch device"})
    quick: bool = field(default=False, metadata={"help": "off unless asked"})
    check: bool = field(default=True, metadata={"help": "on unless turned off"})
    count: int = field(default=3, metadata={"help": "a number"})


def test_parse_keeps_boolean_defaults_and_can_turn_them_off(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["x"])
    args = parse(_Args, "test")
    assert args.quick is False and args.check is True and args.count == 3
    monkeypatch.setattr(sys, "argv", ["x", "--quick", "--no-check", "--count", "5"])
    args = parse(_Args, "test")
    assert args.quick is True and args.check is False and args.count == 5
