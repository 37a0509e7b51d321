#!/usr/bin/env python3
"""Generate the stand-in's uORB topic headers from the field lists in fields.toml.

Writes into uORB/topics/ (next to this folder's parent):
  <message>.h       one per message (snake_case of the .msg name), laid out the way PX4's
                    Tools/msg/templates/uorb/msg.h.em lays it out: C constants as #define, the
                    struct <message>_s with its fields sorted by PX4's rule and PX4's padding
                    fields, C++ constants as static constexpr members, px4::msg::<Name>, one
                    ORB_DECLARE per topic, the print_message declaration.
  topics.cpp        the ORB_DEFINE of every topic (PX4 puts each in <message>.cpp, msg.cpp.em).
  uORBTopics.hpp    ORB_TOPICS_COUNT, enum class ORB_ID : orb_id_size_t, get_orb_meta (uORBTopics.hpp.em).
  uORBTopics.cpp    the topic list behind orb_get_topics() and get_orb_meta() (uORBTopics.cpp.em).

PX4's rules, read in PX4-Autopilot (file @ commit as the search index holds it):
  Tools/msg/px_generate_uorb_topic_helper.py @ 5cda32d5565b9047eb792056cb8c2aaf6da5c2a3
    - sizeof_field_type(): the size of a field's element type (bool/char/int8/uint8 1, int16/uint16 2,
      int32/uint32/float32 4, int64/uint64/float64 8), 0 for a nested message;
    - the fields are sorted by that size, largest first, with a stable sort (the template:
      sorted(spec.parsed_fields(), key=sizeof_field_type, reverse=True)), so nested messages go last;
    - add_padding_bytes(): align_to = 8; before each nested message and at the end of the struct
      the running size is padded to a multiple of 8 with uint8 fields _padding0, _padding1, ...
      ("// required for logger"); a nested message counts with its own padded size;
    - get_message_hash(): 32-bit FNV-1a (offset 0x811c9dc5, prime 0x01000193) over
      "<type> <name>\\n" for every field in the .msg order, a nested message's fields following it.
  Tools/msg/templates/uorb/msg.h.em @ 94a1177964563279e7d2f8b2ed9bfb5d32850d85 (the header layout)
  Tools/msg/templates/uorb/msg.cpp.em @ 04737f32512a23113ab01d1747f6ac53afb53110 (ORB_DEFINE with the
    size without end padding and the message hash; the queue length argument follows
    PR #22815, "uORB: make queue size (ORB_QUEUE_LENGTH) completely static", see uORB/uORB.h)
  Tools/msg/templates/uorb/uORBTopics.hpp.em @ 1e944a5a8cc08b2bd95dc978ce006eb5a1980128
  Tools/msg/px_generate_uorb_topic_files.py @ 0290a619e1612dc01681292f8d083432fedead4b
    (topic names from "# TOPICS" lines, else the snake_case file name; a uint64 timestamp is required)

Differences from PX4's generator: no logger field strings (__orb_*_fields), no print_message
definitions, no ROS 2 / DDS / IDL / JSON output; ORB_ID values number this stand-in's topics only
(sorted by name), so they differ from a PX4 build's.

Usage: python gen_topics.py [--fields fields.toml] [--out DIR]   (default DIR: ../uORB/topics)
Exit status 2 with "gen_topics.py: error: <file>: message <Name>: ..." on a malformed field list.
"""
from __future__ import annotations

import argparse
import re
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_FIELDS = HERE / "fields.toml"
DEFAULT_OUT = HERE.parent / "uORB" / "topics"

# PX4's type_map and msgtype_size_map (px_generate_uorb_topic_helper.py)
BUILTIN = {
    "int8": ("int8_t", 1), "int16": ("int16_t", 2), "int32": ("int32_t", 4), "int64": ("int64_t", 8),
    "uint8": ("uint8_t", 1), "uint16": ("uint16_t", 2), "uint32": ("uint32_t", 4), "uint64": ("uint64_t", 8),
    "float32": ("float", 4), "float64": ("double", 8), "bool": ("bool", 1), "char": ("char", 1),
}
INT_RANGE = {
    "int8": (-2**7, 2**7 - 1), "int16": (-2**15, 2**15 - 1), "int32": (-2**31, 2**31 - 1),
    "int64": (-2**63, 2**63 - 1), "uint8": (0, 2**8 - 1), "uint16": (0, 2**16 - 1),
    "uint32": (0, 2**32 - 1), "uint64": (0, 2**64 - 1),
}
ALIGN_TO = 8  # "this is always 8, because of the 64bit timestamp" (PX4)
MESSAGE_KEYS = {"px4_commit", "path", "topics", "fields", "constants"}


class FieldListError(Exception):
    """A malformed field list; the message names the file, the message and the field."""


@dataclass
class Field:
    type: str          # as written: "float32[3]", "Event[5]"
    base: str          # "float32", "Event"
    array_len: int     # 0 for a scalar
    name: str

    @property
    def nested(self) -> bool:
        return self.base not in BUILTIN

    @property
    def count(self) -> int:
        return self.array_len or 1


@dataclass
class Constant:
    type: str
    name: str
    value: int


@dataclass
class Message:
    name: str                       # PascalCase .msg name
    source: str                     # where the list was read (for the header comment)
    fields: list[Field]
    constants: list[Constant]
    topics: list[str]
    px4_commit: str | None = None
    path: str | None = None

    @property
    def snake(self) -> str:
        return snake_case(self.name)

    def queue_length(self) -> int:
        for c in self.constants:
            if c.name == "ORB_QUEUE_LENGTH":
                return c.value
        return 1


@dataclass
class Slot:
    """One member of the generated struct, in struct order."""
    decl_type: str     # C type as printed: "float", "struct event_s"
    name: str
    array_len: int
    elem_size: int
    padding: bool = False
    nested: str | None = None   # message name of a nested member


@dataclass
class Layout:
    slots: list[Slot] = field(default_factory=list)
    size: int = 0
    end_padding: int = 0


def snake_case(pascal: str) -> str:
    """PX4's PascalCase -> snake_case (re.sub(r'(?<!^)(?=[A-Z])', '_', name).lower())."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", pascal).lower()


# ---------------------------------------------------------------------------------------------- input

_FIELD_RE = re.compile(r"^(\S+)\s+(\S+)$")
_TYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_CONST_RE = re.compile(r"^(\S+)\s+([A-Za-z][A-Za-z0-9_]*)\s*=\s*(\S+)$")
_TOPIC_RE = re.compile(r"^[a-z][a-z0-9_]*$")


def _parse_field(where: str, text: str) -> Field:
    m = _FIELD_RE.match(text.strip()) if isinstance(text, str) else None
    if not m:
        raise FieldListError(f"{where}: field {text!r}: expected \"<type> <name>\"")
    type_text, name = m.groups()
    t = _TYPE_RE.match(type_text)
    if not t:
        raise FieldListError(f"{where}: field '{name}': malformed type '{type_text}'")
    if not _NAME_RE.match(name):
        raise FieldListError(f"{where}: field '{name}': malformed name")
    if any(ch.isupper() for ch in name):  # PX4's print_field_def asserts this
        raise FieldListError(f"{where}: field '{name}': field names must not contain upper case letters")
    array_len = int(t.group(2)) if t.group(2) is not None else 0
    if t.group(2) is not None and array_len < 1:
        raise FieldListError(f"{where}: field '{name}': array length must be at least 1")
    return Field(type=type_text, base=t.group(1), array_len=array_len, name=name)


def _parse_constant(where: str, text: str) -> Constant:
    m = _CONST_RE.match(text.strip()) if isinstance(text, str) else None
    if not m:
        raise FieldListError(f"{where}: constant {text!r}: expected \"<type> <NAME> = <value>\"")
    ctype, name, value = m.groups()
    if ctype not in INT_RANGE:
        raise FieldListError(f"{where}: constant '{name}': type '{ctype}' is not an integer type "
                             "(PX4's template prints constants as integers)")
    try:
        ivalue = int(value, 0)
    except ValueError:
        raise FieldListError(f"{where}: constant '{name}': value '{value}' is not an integer") from None
    lo, hi = INT_RANGE[ctype]
    if not lo <= ivalue <= hi:
        raise FieldListError(f"{where}: constant '{name}': value {ivalue} does not fit {ctype}")
    return Constant(type=ctype, name=name, value=ivalue)


def parse_msg_text(text: str) -> tuple[list[str], list[str], list[str]]:
    """Split a .msg file into (fields, constants, topics) text, the way genmsg reads it: '#' starts a
    comment, "type NAME = value" is a constant, "type name" a field, "# TOPICS a b" names topics."""
    fields, constants, topics = [], [], []
    for raw in text.splitlines():
        if raw.startswith("# TOPICS "):
            topics += raw[len("# TOPICS "):].split()
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        (constants if "=" in line else fields).append(line)
    return fields, constants, topics


def load_messages(path: Path) -> dict[str, Message]:
    """Read and check the field lists; raise FieldListError naming the message and the field."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise FieldListError(f"{path}: not valid TOML: {e}") from None
    table = doc.get("messages")
    if not isinstance(table, dict) or not table:
        raise FieldListError(f"{path}: no [messages.<Name>] tables")
    messages: dict[str, Message] = {}
    for name, m in table.items():
        where = f"{path.name}: message {name}"
        if not re.match(r"^[A-Z][A-Za-z0-9]*$", name):
            raise FieldListError(f"{where}: message names are PascalCase .msg names")
        if not isinstance(m, dict):
            raise FieldListError(f"{where}: expected a table")
        if "msg_file" in m:
            if set(m) != {"msg_file"}:
                raise FieldListError(f"{where}: a msg_file message has no other keys")
            msg_path = (path.parent / m["msg_file"]).resolve()
            try:
                ftext, ctext, topics = parse_msg_text(msg_path.read_text())
            except OSError as e:
                raise FieldListError(f"{where}: cannot read msg_file: {e}") from None
            source, commit, px4_path = str(m["msg_file"]), None, None
        else:
            unknown = set(m) - MESSAGE_KEYS
            if unknown:
                raise FieldListError(f"{where}: unknown key(s) {sorted(unknown)}")
            for key in ("px4_commit", "path", "fields", "constants"):
                if key not in m:
                    raise FieldListError(f"{where}: missing '{key}'")
            commit, px4_path = m["px4_commit"], m["path"]
            if not (isinstance(commit, str) and re.fullmatch(r"[0-9a-f]{40}", commit)):
                raise FieldListError(f"{where}: px4_commit must be a 40-digit commit hash")
            if not (isinstance(px4_path, str) and re.fullmatch(r"msg/(versioned/)?" + name + r"\.msg", px4_path)):
                raise FieldListError(f"{where}: path must be msg/{name}.msg or msg/versioned/{name}.msg")
            if not isinstance(m["fields"], list) or not isinstance(m["constants"], list):
                raise FieldListError(f"{where}: fields and constants are lists of strings")
            ftext, ctext, topics = m["fields"], m["constants"], list(m.get("topics", []))
            source = f"PX4 {px4_path} at {commit}"
        fields = [_parse_field(where, t) for t in ftext]
        constants = [_parse_constant(where, t) for t in ctext]
        seen: set[str] = set()
        for f in fields:
            if f.name in seen:
                raise FieldListError(f"{where}: field '{f.name}': duplicate field")
            seen.add(f.name)
        cseen: set[str] = set()
        for c in constants:
            if c.name in cseen:
                raise FieldListError(f"{where}: constant '{c.name}': duplicate constant")
            cseen.add(c.name)
            if c.name == "ORB_QUEUE_LENGTH" and (c.type != "uint8" or c.value < 1):
                raise FieldListError(f"{where}: constant 'ORB_QUEUE_LENGTH': must be a uint8 of at least 1")
        ts = [f for f in fields if f.name == "timestamp"]
        if not ts:
            raise FieldListError(f"{where}: field 'timestamp': missing (PX4 requires a uint64 timestamp)")
        if ts[0].type != "uint64":
            raise FieldListError(f"{where}: field 'timestamp': type is {ts[0].type}, PX4 requires uint64")
        if not topics:
            topics = [snake_case(name)]
        for t in topics:
            if not _TOPIC_RE.match(t):
                raise FieldListError(f"{where}: topic '{t}': topic names are snake_case")
        messages[name] = Message(name=name, source=source, fields=fields, constants=constants,
                                 topics=topics, px4_commit=commit, path=px4_path)
    # cross-message checks: nested types exist, no cycles, topic names unique
    for msg in messages.values():
        for f in msg.fields:
            if f.nested and f.base not in messages:
                raise FieldListError(f"{path.name}: message {msg.name}: field '{f.name}': unknown type "
                                     f"'{f.base}' (neither a PX4 built-in type nor a message of this file)")
    for msg in messages.values():
        _check_acyclic(path, messages, msg.name, [])
    owner: dict[str, str] = {}
    for msg in messages.values():
        for t in msg.topics:
            if t in owner:
                raise FieldListError(f"{path.name}: message {msg.name}: topic '{t}': also a topic of {owner[t]}")
            owner[t] = msg.name
    return messages


def _check_acyclic(path: Path, messages: dict[str, Message], name: str, stack: list[str]) -> None:
    if name in stack:
        raise FieldListError(f"{path.name}: message {stack[0]}: nested messages form a cycle: "
                             + " -> ".join(stack + [name]))
    for f in messages[name].fields:
        if f.nested:
            _check_acyclic(path, messages, f.base, stack + [name])


# --------------------------------------------------------------------------------------------- layout

def element_size(f: Field) -> int:
    """PX4's sizeof_field_type: the built-in element size, 0 for a nested message (sorts last)."""
    return BUILTIN[f.base][1] if not f.nested else 0


def _padded(fields: list[Field], messages: dict[str, Message]) -> Layout:
    """PX4's add_padding_bytes over `fields` in the given order."""
    lay = Layout()
    pad_idx = 0
    for f in fields:
        if f.nested:
            pad = ALIGN_TO - lay.size % ALIGN_TO
            if pad != ALIGN_TO:
                lay.slots.append(Slot("uint8_t", f"_padding{pad_idx}", pad, 1, padding=True))
                pad_idx += 1
                lay.size += pad
            # PX4 sizes a nested message by add_padding_bytes over its fields in .msg order
            nested_size = _padded(messages[f.base].fields, messages).size
            if nested_size != layout(messages[f.base], messages).size:
                raise FieldListError(f"message {f.base}: PX4's size of the nested message (fields in .msg "
                                     "order) differs from its struct's size; not supported")
            lay.slots.append(Slot(f"struct {snake_case(f.base)}_s", f.name, f.array_len, nested_size,
                                  nested=f.base))
            lay.size += nested_size * f.count
        else:
            ctype, size = BUILTIN[f.base]
            lay.slots.append(Slot(ctype, f.name, f.array_len, size))
            lay.size += size * f.count
    pad = ALIGN_TO - lay.size % ALIGN_TO
    if pad != ALIGN_TO:
        lay.slots.append(Slot("uint8_t", f"_padding{pad_idx}", pad, 1, padding=True))
        lay.size += pad
        lay.end_padding = pad
    return lay


def layout(msg: Message, messages: dict[str, Message]) -> Layout:
    """The struct of `msg`: fields sorted by element size, largest first (stable), then PX4's padding."""
    return _padded(sorted(msg.fields, key=element_size, reverse=True), messages)


def _hash_text(msg: Message, messages: dict[str, Message]) -> str:
    out = ""
    for f in msg.fields:
        out += f"{f.type} {f.name}\n"
        if f.nested:
            out += _hash_text(messages[f.base], messages)
    return out


def message_hash(msg: Message, messages: dict[str, Message]) -> int:
    """PX4's get_message_hash: FNV-1a 32 over the field text."""
    h = 0x811C9DC5
    for ch in _hash_text(msg, messages):
        h = ((h ^ ord(ch)) * 0x01000193) & 0xFFFFFFFF
    return h


# ------------------------------------------------------------------------------------------- output

def _banner(what: str) -> str:
    return (f"/* Generated by host_tests/px4_standin/msg/gen_topics.py from msg/fields.toml: {what}.\n"
            " * Do not edit; regenerate with: python host_tests/px4_standin/msg/gen_topics.py */\n")


def render_header(msg: Message, messages: dict[str, Message]) -> str:
    lay = layout(msg, messages)
    struct = f"{msg.snake}_s"
    upper = msg.snake.upper()
    out = [_banner(msg.source), "#pragma once\n\n#include <uORB/uORB.h>\n"]
    deps = sorted({snake_case(f.base) for f in msg.fields if f.nested})
    out += [f"#include <uORB/topics/{d}.h>\n" for d in deps]
    out.append("\n#ifndef __cplusplus\n")
    out += [f"#define {upper}_{c.name} {c.value}\n" for c in msg.constants]
    out.append("#endif\n\n")
    out.append(f"#ifdef __cplusplus\nstruct __EXPORT {struct} {{\n#else\nstruct {struct} {{\n#endif\n")
    for s in lay.slots:
        arr = f"[{s.array_len}]" if s.array_len else ""
        comment = " // required for logger" if s.padding else ""
        out.append(f"\t{s.decl_type} {s.name}{arr};{comment}\n")
    out.append("\n#ifdef __cplusplus\n")
    out += [f"\tstatic constexpr {BUILTIN[c.type][0]} {c.name} = {c.value};\n" for c in msg.constants]
    out.append("#endif\n};\n\n")
    out.append(f"#ifdef __cplusplus\nnamespace px4 {{\n\tnamespace msg {{\n\t\tusing {msg.name} = {struct};\n"
               "\t} // namespace msg\n} // namespace px4\n#endif\n\n")
    out.append("/* register this as object request broker structure */\n")
    out += [f"ORB_DECLARE({t});\n" for t in msg.topics]
    out.append(f"\n#ifdef __cplusplus\nvoid print_message(const orb_metadata *meta, const {struct}& message);\n#endif\n")
    return "".join(out)


def all_topics(messages: dict[str, Message]) -> list[tuple[str, Message]]:
    return sorted(((t, m) for m in messages.values() for t in m.topics), key=lambda tm: tm[0])


def render_topics_cpp(messages: dict[str, Message]) -> str:
    out = [_banner("the metadata (ORB_DEFINE) of every topic"), "\n#include <uORB/topics/uORBTopics.hpp>\n"]
    out += [f"#include <uORB/topics/{m.snake}.h>\n" for m in sorted(messages.values(), key=lambda m: m.snake)]
    out.append("\n")
    for topic, msg in all_topics(messages):
        lay = layout(msg, messages)
        out.append(f"ORB_DEFINE({topic}, struct {msg.snake}_s, {lay.size - lay.end_padding}, "
                   f"{message_hash(msg, messages)}u, static_cast<orb_id_size_t>(ORB_ID::{topic}), "
                   f"{msg.queue_length()});\n")
    return "".join(out)


def render_uorbtopics_hpp(messages: dict[str, Message]) -> str:
    topics = [t for t, _ in all_topics(messages)]
    out = [_banner("the list of topics"), "#pragma once\n\n#include <stddef.h>\n\n#include <uORB/uORB.h>\n\n",
           f"static constexpr size_t ORB_TOPICS_COUNT{{{len(topics)}}};\n",
           "static constexpr size_t orb_topics_count() { return ORB_TOPICS_COUNT; }\n",
           f"static constexpr size_t ORB_MAX_TOPIC_NAME_LENGTH{{{max(len(t) for t in topics)}}};\n\n",
           "/*\n * Returns array of topics metadata\n */\n",
           "extern const struct orb_metadata *const *orb_get_topics() __EXPORT;\n\n",
           "enum class ORB_ID : orb_id_size_t {\n"]
    out += [f"\t{t} = {i},\n" for i, t in enumerate(topics)]
    out.append("\tINVALID\n};\n\nconst struct orb_metadata *get_orb_meta(ORB_ID id);\n")
    return "".join(out)


def render_uorbtopics_cpp(messages: dict[str, Message]) -> str:
    topics = [t for t, _ in all_topics(messages)]
    out = [_banner("the list of topics"), "\n#include <uORB/topics/uORBTopics.hpp>\n"]
    out += [f"#include <uORB/topics/{m.snake}.h>\n" for m in sorted(messages.values(), key=lambda m: m.snake)]
    out.append("\nstatic constexpr const struct orb_metadata *const uorb_topics_list[ORB_TOPICS_COUNT] = {\n")
    out += [f"\tORB_ID({t}),\n" for t in topics]
    out.append("};\n\nconst struct orb_metadata *const *orb_get_topics()\n{\n\treturn uorb_topics_list;\n}\n\n"
               "const struct orb_metadata *get_orb_meta(ORB_ID id)\n{\n"
               "\tif (id == ORB_ID::INVALID) {\n\t\treturn nullptr;\n\t}\n\n"
               "\treturn uorb_topics_list[static_cast<orb_id_size_t>(id)];\n}\n")
    return "".join(out)


def render_all(fields_path: Path = DEFAULT_FIELDS) -> dict[str, str]:
    """{file name: text} of every generated file."""
    messages = load_messages(fields_path)
    files = {f"{m.snake}.h": render_header(m, messages) for m in messages.values()}
    files["topics.cpp"] = render_topics_cpp(messages)
    files["uORBTopics.hpp"] = render_uorbtopics_hpp(messages)
    files["uORBTopics.cpp"] = render_uorbtopics_cpp(messages)
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", type=Path, default=DEFAULT_FIELDS, help="field lists (TOML)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (uORB/topics)")
    args = ap.parse_args(argv)
    try:
        files = render_all(args.fields)
    except FieldListError as e:
        print(f"gen_topics.py: error: {e}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    stale = sorted(p.name for p in args.out.iterdir() if p.is_file() and p.name not in files)
    for name, text in files.items():
        (args.out / name).write_text(text)
    for name in stale:  # the folder holds generated files only
        (args.out / name).unlink()
    print(f"gen_topics.py: wrote {len(files)} files to {args.out}" + (f", removed {stale}" if stale else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
