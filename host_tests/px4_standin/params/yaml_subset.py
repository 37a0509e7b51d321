"""A reader for the subset of YAML that PX4's module.yaml files use (no dependency).

PyYAML is not a dependency of this project, so module.yaml is read by this small parser. It
accepts block mappings and block sequences (by indentation), plain, single- and double-quoted
scalars, plain scalars continued on more-indented lines (folded with spaces), literal (|, |-) and
folded (>, >-) block scalars (no '+' chomping, no explicit indentation indicator), and comments. Plain scalars resolve as PyYAML's safe loader resolves
them (YAML 1.1): null (~, null, empty), booleans (true/false/yes/no/on/off), integers (decimal,
0x, 0o, 0b), floats (with a dot, or .inf/.nan), everything else a string. Anything else (flow
collections, anchors, tags, multi-document streams, tabs in indentation, duplicate keys) is
rejected with YamlError naming the line; nothing is guessed.
"""
from __future__ import annotations

import re


class YamlError(ValueError):
    pass


_INT = re.compile(r"^[-+]?(0|[1-9][0-9_]*)$")
_HEX = re.compile(r"^[-+]?0x[0-9a-fA-F_]+$")
_OCT = re.compile(r"^[-+]?0o[0-7_]+$")
_BIN = re.compile(r"^[-+]?0b[01_]+$")
_FLOAT = re.compile(r"^[-+]?([0-9][0-9_]*)?\.[0-9_]*([eE][-+][0-9]+)?$")
_BOOL = {"true": True, "True": True, "TRUE": True, "yes": True, "Yes": True, "YES": True, "on": True,
         "On": True, "ON": True, "false": False, "False": False, "FALSE": False, "no": False, "No": False,
         "NO": False, "off": False, "Off": False, "OFF": False}
_NULL = {"~", "null", "Null", "NULL", ""}


def _resolve(text: str):
    if text in _NULL:
        return None
    if text in _BOOL:
        return _BOOL[text]
    t = text.replace("_", "")
    if _INT.match(text):
        return int(t)
    if _HEX.match(text) or _OCT.match(text) or _BIN.match(text):
        return int(t, 0)
    if _FLOAT.match(text) and any(ch.isdigit() for ch in text):
        return float(t)
    low = text.lower()
    if low in (".inf", "+.inf"):
        return float("inf")
    if low == "-.inf":
        return float("-inf")
    if low == ".nan":
        return float("nan")
    return text


def _strip_comment(s: str) -> str:
    """Remove a ' #' comment from a plain (unquoted) value."""
    m = re.search(r"(^|\s)#", s)
    return s[:m.start()].rstrip() if m else s.rstrip()


class _Lines:
    def __init__(self, text: str):
        self.raw = text.splitlines()
        self.i = 0

    def significant(self, j: int) -> bool:
        s = self.raw[j].strip()
        return bool(s) and not s.startswith("#")

    def skip_blank(self) -> None:
        while self.i < len(self.raw) and not self.significant(self.i):
            self.i += 1

    def indent(self, j: int) -> int:
        line = self.raw[j]
        lead = line[:len(line) - len(line.lstrip(" \t"))]
        if "\t" in lead:
            raise YamlError(f"line {j + 1}: tab in indentation")
        return len(lead)


def load(text: str):
    """Parse `text`; return dicts, lists and scalars like yaml.safe_load."""
    lines = _Lines(text)
    for n, line in enumerate(lines.raw):
        s = line.strip()
        if s in ("---", "...") or s.startswith("%") or s.startswith("--- "):
            raise YamlError(f"line {n + 1}: document markers and directives are not supported")
    lines.skip_blank()
    if lines.i >= len(lines.raw):
        return None
    value = _node(lines, lines.indent(lines.i))
    lines.skip_blank()
    if lines.i < len(lines.raw):
        raise YamlError(f"line {lines.i + 1}: unexpected indentation")
    return value


def _node(lines: _Lines, indent: int):
    """A block node whose first line is lines.i at exactly `indent`."""
    content = lines.raw[lines.i].strip()
    if content == "-" or content.startswith("- "):
        return _sequence(lines, indent)
    return _mapping(lines, indent)


def _sequence(lines: _Lines, indent: int) -> list:
    out = []
    while True:
        lines.skip_blank()
        if lines.i >= len(lines.raw) or lines.indent(lines.i) != indent:
            break
        line = lines.raw[lines.i]
        content = line.strip()
        if not (content == "-" or content.startswith("- ")):
            break
        rest = content[1:].lstrip(" ")
        if not rest or rest.startswith("#"):
            lines.i += 1
            lines.skip_blank()
            if lines.i >= len(lines.raw) or lines.indent(lines.i) <= indent:
                out.append(None)
            else:
                out.append(_node(lines, lines.indent(lines.i)))
            continue
        item_indent = indent + (len(content) - len(rest))
        # an item's content is parsed as if it started on its own line at item_indent
        lines.raw[lines.i] = " " * item_indent + rest
        if _is_key_line(rest) or rest == "-" or rest.startswith("- "):
            out.append(_node(lines, item_indent))
        else:
            out.append(_scalar_value(lines, rest, indent, lines.i))
    return out


_KEY = re.compile(r"^(?:'((?:[^']|'')*)'|\"((?:[^\"\\]|\\.)*)\"|([^\s#'\"\[\]{},&*!|>%@`-][^:#]*?|-[^\s:#][^:#]*?))\s*:(?:\s+|$)")


def _is_key_line(content: str) -> bool:
    return bool(_KEY.match(content))


def _mapping(lines: _Lines, indent: int) -> dict:
    out: dict = {}
    while True:
        lines.skip_blank()
        if lines.i >= len(lines.raw):
            break
        cur = lines.indent(lines.i)
        if cur < indent:
            break
        if cur > indent:
            raise YamlError(f"line {lines.i + 1}: unexpected indentation")
        content = lines.raw[lines.i].strip()
        if content == "-" or content.startswith("- "):
            break
        m = _KEY.match(content)
        if not m:
            raise YamlError(f"line {lines.i + 1}: expected 'key: value'")
        if m.group(1) is not None:
            key = m.group(1).replace("''", "'")
        elif m.group(2) is not None:
            key = _unescape_double(m.group(2), lines.i)
        else:
            key = _resolve(m.group(3).strip())
        if isinstance(key, (list, dict)) or key is None:
            raise YamlError(f"line {lines.i + 1}: unsupported key")
        if key in out:
            raise YamlError(f"line {lines.i + 1}: duplicate key '{key}'")
        rest = content[m.end():]
        row = lines.i
        if not rest or rest.startswith("#"):
            lines.i += 1
            lines.skip_blank()
            if lines.i < len(lines.raw) and lines.indent(lines.i) > indent:
                out[key] = _node(lines, lines.indent(lines.i))
            elif (lines.i < len(lines.raw) and lines.indent(lines.i) == indent
                  and (lines.raw[lines.i].strip() == "-" or lines.raw[lines.i].strip().startswith("- "))):
                out[key] = _sequence(lines, indent)  # a sequence may sit at its key's indentation
            else:
                out[key] = None
        else:
            out[key] = _scalar_value(lines, rest, indent, row)
    return out


def _unescape_double(s: str, row: int) -> str:
    simple = {"n": "\n", "t": "\t", '"': '"', "\\": "\\", "/": "/", "0": "\0", " ": " ", "r": "\r"}
    out, k = [], 0
    while k < len(s):
        ch = s[k]
        if ch == "\\":
            if k + 1 >= len(s) or s[k + 1] not in simple:
                raise YamlError(f"line {row + 1}: unsupported escape in a double-quoted string")
            out.append(simple[s[k + 1]])
            k += 2
        else:
            out.append(ch)
            k += 1
    return "".join(out)


def _scalar_value(lines: _Lines, rest: str, parent_indent: int, row: int):
    """The value `rest` that follows 'key:' or '- ' on line `row`; advances lines.i past it."""
    if rest[0] in "[{":
        raise YamlError(f"line {row + 1}: flow collections are not supported")
    if rest[0] in "&*!":
        raise YamlError(f"line {row + 1}: anchors, aliases and tags are not supported")
    if rest[0] in "|>":
        m = re.match(r"^([|>])(-?)\s*(#.*)?$", rest)
        if not m:
            raise YamlError(f"line {row + 1}: unsupported block scalar header '{rest}'")
        return _block_scalar(lines, m.group(1), m.group(2), parent_indent, row)
    if rest[0] == "'":
        m = re.match(r"^'((?:[^']|'')*)'\s*(#.*)?$", rest)
        if not m:
            raise YamlError(f"line {row + 1}: unterminated or multi-line single-quoted string")
        lines.i = row + 1
        return m.group(1).replace("''", "'")
    if rest[0] == '"':
        m = re.match(r'^"((?:[^"\\]|\\.)*)"\s*(#.*)?$', rest)
        if not m:
            raise YamlError(f"line {row + 1}: unterminated or multi-line double-quoted string")
        lines.i = row + 1
        return _unescape_double(m.group(1), row)
    # plain scalar, possibly continued on more-indented lines
    parts = [_strip_comment(rest)]
    j = row + 1
    while j < len(lines.raw):
        if not lines.raw[j].strip():
            j += 1
            continue
        if lines.raw[j].strip().startswith("#") or lines.indent(j) <= parent_indent:
            break
        cont = lines.raw[j].strip()
        if ": " in _strip_comment(cont) or _strip_comment(cont).endswith(":"):
            raise YamlError(f"line {j + 1}: ': ' inside a continued plain value (quote it)")
        parts.append(_strip_comment(cont))
        j += 1
    lines.i = j
    text = " ".join(p for p in parts if p)
    if len(parts) == 1 and ": " in text:
        raise YamlError(f"line {row + 1}: ': ' inside a plain value (quote it)")
    return _resolve(text) if len(parts) == 1 else text


def _block_scalar(lines: _Lines, style: str, chomp: str, parent_indent: int, row: int) -> str:
    body: list[str] = []
    j = row + 1
    block_indent = None
    while j < len(lines.raw):
        line = lines.raw[j]
        if not line.strip():
            body.append("")
            j += 1
            continue
        ind = lines.indent(j)
        if ind <= parent_indent:
            break
        if block_indent is None:
            block_indent = ind
        if ind < block_indent:
            break
        body.append(line[block_indent:])
        j += 1
    lines.i = j
    while body and body[-1] == "":
        body.pop()  # trailing blank lines: removed by '-', one newline kept by the default (clip)
    if style == "|":
        text = "\n".join(body)
    else:
        text, para = "", []
        for b in body:
            if b == "":
                text += " ".join(para) + "\n"
                para = []
            else:
                para.append(b)
        text += " ".join(para)
    if chomp == "-":
        return text
    return text + "\n" if text else ""
