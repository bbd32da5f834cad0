"""One command-line syntax for every entry point: Hydra overrides, ``key=value``.

``python -m sms.train`` composes its config with Hydra; ``sms.evaluate``, ``sms.grouping``, ``sms.demo``,
``sms.describe`` and ``sms.ablate`` take the same ``key=value`` tokens, parsed by Hydra's own override grammar
(:class:`hydra.core.override_parser.overrides_parser.OverridesParser`: ``20`` is an int, ``true`` a bool,
``null`` None, ``[0,1,2]`` a list, quotes as in Hydra; a leading ``+`` is accepted and means nothing more), and
checked against each entry point's table of :class:`Key`.  A key means the same thing in every entry point that
has it (:data:`COMMON`: ``task``, ``body``, ``stage``, ``threads``, ``run_dir``, ``out`` and the grouping
keys, spelled as in the training config).

Bad input is one line on stderr and exit code 2 (:func:`sms.registry.cli_error`): an unknown key (naming the
valid ones), a value of the wrong type, a sweep (``a,b``: only ``sms.train -m`` sweeps), a ``--flag``.
``--help`` (or ``-h``) prints the entry point's usage and every key with its default and meaning, exit 0.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from sms.registry import cli_error

REQUIRED = object()  #: a key without a default that :func:`parse` leaves out when not given


@dataclasses.dataclass(frozen=True)
class Key:
    """One ``key=value`` of an entry point.

    ``kind``: the value's type (``int``, ``float``, ``bool``, ``str``, ``list``; ``None``: any YAML value);
    a value of another type is refused in one line (an int is a float; a scalar given for a list is a list of
    one).  ``check``: returns the problem with a value of the right type (a sentence), or None.
    ``prefix``: the key is a family ``NAME.<option>`` (e.g. ``grouping.params.k``), each option any value.
    ``text``: free text, taken as typed after the ``=`` (commas, brackets and quotes included), not parsed.
    """

    name: str
    default: Any
    help: str
    kind: type | None = str
    check: Callable[[Any], str | None] | None = None
    prefix: bool = False
    text: bool = False


def positive(name: str, value) -> str | None:
    """A :attr:`Key.check`: at least 1."""
    return None if value >= 1 else f"{name} must be at least 1, got {value!r}"


def _body(name: str, value: str) -> str | None:
    from sms.envs.body import body_names

    if value in body_names() or Path(value).is_file():
        return None
    if value.lower().endswith(".xml") or "/" in value:
        return f"body file {value!r} does not exist (a body is a registry name or a MuJoCo XML file)"
    return f"unknown body {value!r} (not a registry name nor a file); valid choices: {', '.join(body_names())}"


def _choice(kind: str, names: Callable[[], Sequence[str]]):
    def check(name: str, value: str) -> str | None:
        valid = list(names())
        return None if value in valid else f"unknown {kind} {value!r}; valid choices: {', '.join(valid)}"
    return check


def _tasks():
    from sms.envs.tasks import task_names

    return task_names()


def _groupings():
    from sms.conf import options

    return options("grouping")


#: the keys that several entry points share, with one meaning (the training config's where it has the key)
COMMON: dict[str, Key] = {k.name: k for k in (
    Key("task", REQUIRED, "the task (sms/conf/task/<name>.yaml)", str, _choice("task", _tasks)),
    Key("body", REQUIRED, "the body: a registry name (sms/conf/body) or the path of a MuJoCo XML with muscles; "
        "body.name= is the same key", str, _body),
    Key("stage", REQUIRED, "curriculum stage (1-based)", int, positive),
    Key("threads", 1, "torch threads of this process", int, positive),
    Key("run_dir", REQUIRED, "a training run directory (config.yaml, checkpoints/)", str),
    Key("out", REQUIRED, "where the outputs go", str),
    Key("grouping", "dynsyn", "grouping strategy (sms/conf/grouping/<name>.yaml)", str,
        _choice("grouping", _groupings)),
    Key("grouping.params", {}, "an option of the strategy's YAML, e.g. grouping.params.k=20", None, prefix=True),
)}

#: keys spelled two ways in the training config, read as one: ``body.name=`` is ``body=``
ALIASES = {"body.name": "body"}


_KEEP = object()


def common(name: str, default: Any = _KEEP, **changes) -> Key:
    """Key ``name`` of :data:`COMMON`, with this entry point's ``default`` (if given) and ``changes`` (e.g. its
    help text)."""
    if default is not _KEEP:
        changes["default"] = default
    return dataclasses.replace(COMMON[name], **changes)


def usage(prog: str, synopsis: str, keys: Sequence[Key], doc: str | None = None) -> str:
    """``--help``: the synopsis, every key with its default and meaning, then ``doc``."""
    import textwrap

    lines = [f"usage: python -m {prog} {synopsis}".rstrip(), "", "keys (key=value, Hydra's override syntax):"]
    width = max(len(k.name + (".<option>" if k.prefix else "")) for k in keys) + 2
    for k in keys:
        name = k.name + (".<option>" if k.prefix else "")
        default = "" if k.default is REQUIRED or k.prefix else f" (default: {_spelled(k.default)})"
        lines.append(textwrap.fill(f"{k.help}{default}", 112, initial_indent=f"  {name:<{width}}",
                                   subsequent_indent=" " * (width + 2)))
    if doc:
        lines += ["", doc.strip().replace("``", "")]
    return "\n".join(lines)


def _spelled(value: Any) -> str:
    """``value`` as it is typed on the command line."""
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "null"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_spelled(v) for v in value) + "]"
    return str(value)


def _coerce(key: Key, name: str, value: Any) -> Any:
    kind = key.kind
    if kind is None:
        return value
    if kind is list:
        return list(value) if isinstance(value, (list, tuple)) else [value]
    if kind is str:
        if isinstance(value, (dict, list)) or value is None:
            cli_error(f"{name} takes one value, got {value!r}")
        return str(value)
    if kind is bool:
        if not isinstance(value, bool):
            cli_error(f"{name} must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            cli_error(f"{name} must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            cli_error(f"{name} must be a number, got {value!r}")
        return float(value)
    raise TypeError(f"Key {key.name}: unsupported kind {kind}")


def parse(prog: str, argv: Sequence[str] | None, keys: Sequence[Key], *, synopsis: str = "",
          doc: str | None = None, positional: str | None = None,
          rest: Callable[[str, Any, str], bool] | None = None) -> dict[str, Any]:
    """The values of ``argv`` (``sys.argv[1:]`` if None) for the entry point ``prog``, every one checked.

    Returns ``{key: value}`` with the defaults of the keys not given (not those without one, ``REQUIRED``); a
    prefix key is a dict of its options.  ``positional``: the key a bare token (no ``=``) stands for, e.g.
    ``run_dir`` (``python -m sms.evaluate RUN_DIR``); once.  ``rest(name, value, token)``: takes a key this
    entry point does not have (returns True when it is one it passes on, e.g. ``sms.ablate``'s training keys),
    which then lands in the result's ``"_rest"`` list of tokens.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):
        print(usage(prog, synopsis, keys, doc))
        raise SystemExit(0)
    table = {k.name: k for k in keys}
    prefixes = [k for k in keys if k.prefix]
    valid = ", ".join(k.name + (".<option>" if k.prefix else "") for k in keys)
    out: dict[str, Any] = {k.name: ({} if k.prefix else k.default) for k in keys if k.default is not REQUIRED}
    rest_tokens: list[str] = []
    seen: set[str] = set()
    parser = OverridesParser.create()
    for token in argv:
        if token.startswith("-"):
            name = token.lstrip("-").split("=", 1)[0]
            hint = f"{name}=VALUE" if name in table else "key=value"
            cli_error(f"arguments are key=value (Hydra's override syntax), not flags: got {token!r}, use {hint}; "
                      f"valid keys: {valid}")
        if token.startswith("~"):
            cli_error(f"{token!r}: ~ deletes a key of a Hydra config; here leave the key out instead")
        if "=" not in token:
            if positional is None or positional in seen:
                cli_error(f"arguments are key=value, got {token!r}; valid keys: {valid}")
            token = f"{positional}={token}"
        name, text = token.split("=", 1)
        key = table.get(name.lstrip("+"))
        if key is not None and key.text:
            if key.name in seen:
                cli_error(f"{key.name} is given twice")
            seen.add(key.name)
            out[key.name] = text
            continue
        try:
            (override,) = parser.parse_overrides([token])
        except HydraException as exc:
            cli_error(f"cannot parse {token!r}: {' '.join(str(exc).split())[:160]}")
        if override.is_sweep_override():
            cli_error(f"{token!r} is a sweep; one value per key here (sweeps: python -m sms.train -m)")
        name = ALIASES.get(override.key_or_group, override.key_or_group)
        value = override.value()
        family = next((k for k in prefixes if name.startswith(k.name + ".") and len(name) > len(k.name) + 1), None)
        if family is not None:
            out.setdefault(family.name, {})[name[len(family.name) + 1:]] = value
            continue
        key = table.get(name)
        if key is None or key.prefix:
            if rest is not None and rest(name, value, token):
                rest_tokens.append(token)
                continue
            cli_error(f"unknown key {name!r}; valid keys: {valid}")
        if name in seen:
            cli_error(f"{name} is given twice")
        seen.add(name)
        value = _coerce(key, name, value)
        problem = key.check(name, value) if key.check is not None else None
        if problem:
            cli_error(problem)
        out[name] = value
    if rest is not None:
        out["_rest"] = rest_tokens
    return out
