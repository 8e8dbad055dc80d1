"""``contacthmm info``: print a saved model in words."""

from __future__ import annotations


def add_parser(sub, name):
    p = sub.add_parser(name, help="print a saved model in words",
                       description="Print a saved model: its parts (their kinds), modes, transition parameters, emission means.")
    p.add_argument("model", help="model file (JSON)")
    return p


def run(args) -> int:
    from contacthmm.cli._common import load_switching_model

    print(load_switching_model(args.model).describe())
    return 0
