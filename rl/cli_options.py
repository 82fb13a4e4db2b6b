"""Command-line options generated from a config model's fields (``rl.config``).

Each field ``name`` becomes the option ``--name`` (underscores as dashes) whose help is the
field's description and default, and whose value is read and checked by the model
(``rl.config.parse_setting``): a bad one fails while the arguments are parsed, in one line
'--name must be <allowed values>, got '<text>''. An option left out is None in the parsed
arguments, so that the model's default applies (``given`` collects the others); a field
without a default is a required option.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from pydantic import BaseModel

from rl.config import parse_setting, value_kind


def _shown(value: Any) -> str:
    """A default as one would type it ('256,256'; 'none' for None)."""
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return str(value)


def _reader(model: type[BaseModel], name: str) -> Callable[[str], Any]:
    def read(text: str) -> Any:
        try:
            return parse_setting(model, name, text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    read.__name__ = name  # argparse names the type in some messages
    return read


def _metavar(model: type[BaseModel], name: str) -> str:
    kind, _, detail = value_kind(model.model_fields[name].annotation)
    if kind == "choice":
        return "{" + ",".join(map(str, detail)) + "}"
    return {"integer": "N", "number": "X", "sizes": "N,N"}.get(kind, name.upper())


def add_options(parser: argparse.ArgumentParser, model: type[BaseModel], names: Iterable[str],
                *, notes: Mapping[str, str] | None = None) -> None:
    """``--name`` for each of ``model``'s fields ``names`` (``notes``: a few words put in
    front of its help)."""
    for name in names:
        field = model.model_fields[name]
        words = [f"{notes[name]}:"] if notes and name in notes else []
        words += [field.description] if field.description else []
        if not field.is_required():
            words.append(f"(default {_shown(field.get_default(call_default_factory=True))})")
        parser.add_argument(f"--{name.replace('_', '-')}", dest=name,
                            type=_reader(model, name), default=None,
                            required=field.is_required(), metavar=_metavar(model, name),
                            help=" ".join(words).replace("%", "%%"))


def given(args: argparse.Namespace, names: Iterable[str]) -> dict[str, Any]:
    """The options of ``names`` that the command line gave (the others: the model's
    defaults)."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}
