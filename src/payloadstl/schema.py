"""Configuration declared once: frozen dataclasses whose fields are the scenario schema.

A section of a scenario file is a frozen dataclass; each field declared with
:func:`setting` carries its default, unit, one-line doc and allowed range or choices in
the field metadata. One generic loader (:func:`load_section`) turns a TOML table into
the dataclass, checking types, ranges and unknown keys with messages that name the
file, the key and its line; :func:`dump_section` writes the fully resolved section back
as TOML with every key and its doc as a comment (``payloadstl show``).

Field types understood: ``bool``, ``int``, ``float``, ``str``, fixed-length tuples of
floats (``tuple[float, float, float]``), nested section dataclasses (TOML tables) and,
through a ``parse``/``dump`` pair in the metadata, anything else (the explicit Gamma
terms).
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Callable, Collection, Mapping
from dataclasses import MISSING, dataclass
from typing import Any

from payloadstl.errors import ScenarioError


@dataclass(frozen=True)
class Setting:
    """What the schema knows of one key (kept in the field's metadata under ``"setting"``)."""

    doc: str
    unit: str = ""
    choices: Collection[str] | Callable[[], Collection[str]] | None = None
    gt: float | None = None  # value must be > gt
    ge: float | None = None  # value must be >= ge
    le: float | None = None  # value must be <= le
    zero_means: str = ""  # a value 0 is allowed and means this (e.g. "derived")
    parse: Callable[[Any], Any] | None = None
    dump: Callable[[Any], Any] | None = None

    def allowed(self) -> tuple[str, ...] | None:
        if self.choices is None:
            return None
        c = self.choices() if callable(self.choices) else self.choices
        return tuple(c)


def setting(
    default: Any = MISSING,
    doc: str = "",
    *,
    unit: str = "",
    choices: Collection[str] | Callable[[], Collection[str]] | None = None,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    zero_means: str = "",
    parse: Callable[[Any], Any] | None = None,
    dump: Callable[[Any], Any] | None = None,
    default_factory: Callable[[], Any] | None = None,
) -> Any:
    """A dataclass field that is a scenario key (see :class:`Setting`)."""
    meta = {"setting": Setting(doc, unit, choices, gt, ge, le, zero_means, parse, dump)}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def settings_of(cls: type) -> list[tuple[dataclasses.Field[Any], Setting, Any]]:
    """(field, setting, resolved type) of every schema key of a section class, in order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        s = f.metadata.get("setting")
        if s is not None:
            out.append((f, s, hints[f.name]))
    return out


def is_section(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


# ------------------------------------------------------------------ locating keys in TOML text


@dataclass(frozen=True)
class Source:
    """Where a table came from, for messages: the file name and its text (for line numbers)."""

    name: str
    text: str = ""
    overridden: frozenset[str] = frozenset()  # "section.key" set on the command line

    def line_of(self, section: str, key: str) -> int | None:
        """Line number (1-based) of ``key`` in ``[section]`` ("" is the top level), if found."""
        if not self.text:
            return None
        current = ""
        pattern = re.compile(rf"^\s*{re.escape(key)}\s*=")
        header = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\-]+)\s*\]\]?")
        for n, line in enumerate(self.text.splitlines(), start=1):
            m = header.match(line)
            if m:
                current = m.group(1)
                continue
            if current == section and pattern.match(line):
                return n
        return None

    def where(self, section: str, key: str) -> str:
        if _full(section, key) in self.overridden:
            return f"{self.name} (--set {_full(section, key)})"
        line = self.line_of(section, key)
        return f"{self.name}:{line}" if line else self.name


def _full(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


# ------------------------------------------------------------------ loading


def _type_name(tp: Any) -> str:
    if tp is bool:
        return "bool (true or false)"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and args and args[-1] is not Ellipsis:
        return f"{len(args)} numbers"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, s: Setting, full: str, where: str) -> Any:
    if s.parse is not None:
        try:
            return s.parse(value)
        except (ValueError, TypeError) as exc:
            raise ScenarioError(f"{where}: {full}{exc}") from None
    origin = typing.get_origin(tp)
    if tp is bool:
        ok = isinstance(value, bool)
        out: Any = value
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        out = value
    elif tp is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        out = float(value) if ok else None
    elif tp is str:
        ok = isinstance(value, str)
        out = value
    elif origin is tuple:
        args = typing.get_args(tp)
        ok = (
            isinstance(value, list)
            and len(value) == len(args)
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        )
        out = tuple(float(v) for v in value) if ok else None
    else:  # pragma: no cover - a schema bug, not an input error
        raise TypeError(f"{full}: unsupported field type {tp!r}")
    if not ok:
        raise ScenarioError(f"{where}: {full} must be {_type_name(tp)}, got {value!r}")
    _check_range(out, tp, s, full, where)
    return out


def _check_range(value: Any, tp: Any, s: Setting, full: str, where: str) -> None:
    allowed = s.allowed()
    if allowed is not None and value not in allowed:
        names = ", ".join(repr(a) for a in allowed)
        raise ScenarioError(f"{where}: {full} must be one of {names}, got {value!r}")
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, int | float) or isinstance(v, bool):
            continue
        if not math.isfinite(v):
            raise ScenarioError(f"{where}: {full} must be finite, got {value!r}")
        if s.zero_means and v == 0:
            continue
        unit = f" {s.unit}" if s.unit else ""
        zero = f" (or 0: {s.zero_means})" if s.zero_means else ""
        if s.gt is not None and not v > s.gt:
            what = "positive" if s.gt == 0 else f"> {s.gt:g}{unit}"
            raise ScenarioError(f"{where}: {full} must be {what}{zero}, got {value!r}")
        if s.ge is not None and not v >= s.ge:
            raise ScenarioError(f"{where}: {full} must be >= {s.ge:g}{unit}{zero}, got {value!r}")
        if s.le is not None and not v <= s.le:
            raise ScenarioError(f"{where}: {full} must be <= {s.le:g}{unit}, got {value!r}")


def load_section(cls: type, table: Mapping[str, Any], source: Source, section: str = "") -> Any:
    """Build the section dataclass ``cls`` from a TOML table.

    Nested section dataclasses are read from sub-tables of the same name. Unknown keys,
    wrong types and out-of-range values raise :class:`ScenarioError` naming the file,
    line and key.
    """
    specs = settings_of(cls)
    names = {f.name for f, _, _ in specs}
    for key, value in table.items():
        if key in names:
            continue
        where = source.where(section, key)
        if isinstance(value, dict) and not section:
            sections = [f.name for f, _, tp in specs if is_section(tp)]
            raise ScenarioError(f"{where}: unknown section [{key}] (allowed: {', '.join(sections)})")
        plain = [f.name for f, _, tp in specs if not is_section(tp)]
        if section:
            raise ScenarioError(
                f"{where}: unknown key {section}.{key} (allowed in [{section}]: {', '.join(plain)})"
            )
        raise ScenarioError(f"{where}: unknown key {key!r} (allowed: {', '.join(plain)} and sections)")
    kwargs: dict[str, Any] = {}
    for f, s, tp in specs:
        if is_section(tp):
            sub = table.get(f.name, {})
            if not isinstance(sub, dict):
                raise ScenarioError(f"{source.where(section, f.name)}: [{f.name}] must be a table")
            kwargs[f.name] = load_section(tp, sub, source, _full(section, f.name))
        elif f.name in table:
            where = source.where(section, f.name)
            kwargs[f.name] = _convert(table[f.name], tp, s, _full(section, f.name), where)
    try:
        return cls(**kwargs)
    except ScenarioError as exc:
        raise ScenarioError(f"{source.name}: {exc}") from None
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"{source.name}: [{section or 'top level'}]: {exc}") from None


# ------------------------------------------------------------------ dumping


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, str):
        if "\n" in v:
            return '"""\n' + v.strip("\n").replace("\\", "\\\\").replace('"""', '\\"""') + '\n"""'
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _comment(s: Setting) -> str:
    text = s.doc + (f" [{s.unit}]" if s.unit else "")
    allowed = s.allowed()
    if allowed is not None:
        text += "; one of: " + ", ".join(allowed)
    if s.zero_means:
        text += f"; 0 = {s.zero_means}"
    return text


def dump_section(obj: Any, section: str = "") -> str:
    """TOML text of a section dataclass: every key with its value and doc comment."""
    lines: list[str] = []
    tables: list[str] = []
    arrays: list[str] = []
    for f, s, tp in settings_of(type(obj)):
        value = getattr(obj, f.name)
        if is_section(tp):
            tables.append(dump_section(value, _full(section, f.name)))
            continue
        if s.dump is not None:
            dumped = s.dump(value)
            if isinstance(dumped, list) and all(isinstance(x, dict) for x in dumped):
                for item in dumped:
                    arrays.append(f"\n[[{_full(section, f.name)}]]  # {s.doc}")
                    arrays.extend(f"{k} = {_toml_value(x)}" for k, x in item.items())
                if not dumped:
                    lines.append(f"# {f.name}: none ({s.doc})")
                continue
            value = dumped
        text = f"{f.name} = {_toml_value(value)}"
        lines.append(f"{text:<32} # {_comment(s)}" if "\n" not in text else f"# {_comment(s)}\n{text}")
    head = [f"[{section}]"] if section else []
    body = "\n".join(head + lines + arrays)
    return "\n\n".join([body, *tables]) if tables else body
