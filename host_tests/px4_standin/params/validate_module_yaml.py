#!/usr/bin/env python3
"""Check a module.yaml against the rules PX4 applies to it.

Rules (PX4-Autopilot, file @ commit as the search index holds it):

  validation/module_schema.yaml @ 07967c0d0442b8d79c0a82d9dec9696b1b46aeb0 (a Cerberus schema;
  Cerberus rejects keys the schema does not name, and its `regex` must match the whole string):
    module_name         required, a string
    parameters          a list of at least one group; a group: `group` (required, string) and
                        `definitions` (a dict)
    parameter names     match [0-9A-Z_]+(\\$\\{i\\}[0-9A-Z_]*)?
    a definition        a dict with only the keys description, type, min, max, decimal, increment,
                        unit, bit, values, default, category, volatile, reboot_required,
                        num_instances, instance_start, instance_start_label, requires_ethernet
    description         required dict of `short` (required string, at most 70 characters, one
                        non-empty line: [^\\n]+) and `long` (optional string)
    type                required, one of int32, float, boolean, enum, bitmask
    min max decimal increment   numbers
    unit                one of the schema's list of units
    bit, values         dicts of integer keys to strings
    default             required: a boolean, a number, or a non-empty list of them
    category            Developer or System;  volatile, reboot_required, requires_ethernet booleans
    num_instances       integer >= 1;  instance_start, instance_start_label integers
  src/lib/parameters/px4params/srcparser.py @ 7c7a3c117a9ee71ee1592733352fa852f89bf1cf,
  SourceParser.Validate() (run on the parameters generated from module.yaml):
    names at most 16 characters (after ${i} is expanded), no name defined twice, a numeric
    default, default >= min and default <= max, enum values and bitmask bits with non-empty
    descriptions, each bitmask bit 2**bit within [min, max]
  Tools/module_config/generate_params.py @ 0a18d30c3f3dedba30dec2c32789693baa64e99f:
    an enum has `values` (read unconditionally); a list default has num_instances entries;
    int32, boolean, enum and bitmask parameters become PARAM_DEFINE_INT32, so their default is an
    integer (or a boolean)

Stand-in rules, not PX4's (marked "[stand-in]" in the messages): an enum's default is one of its
values, a boolean's default is 0 or 1. The sections serial_config, actuator_output and mixer are
reported as unsupported rather than silently passed (payload_mpc has none).

Usage: python validate_module_yaml.py module.yaml [...]   -> exit 1 and one line per violation.
As a library: validate(doc, source) on the parsed structure (yaml_subset.load or yaml.safe_load).
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from yaml_subset import YamlError, load  # noqa: E402
else:
    from .yaml_subset import YamlError, load

TOP_KEYS = {"module_name", "serial_config", "parameters", "actuator_output", "mixer"}
UNSUPPORTED_SECTIONS = {"serial_config", "actuator_output", "mixer"}
GROUP_KEYS = {"group", "definitions"}
DEFINITION_KEYS = {"description", "type", "min", "max", "decimal", "increment", "unit", "bit", "values",
                   "default", "category", "volatile", "reboot_required", "num_instances", "instance_start",
                   "instance_start_label", "requires_ethernet"}
TYPES = ("int32", "float", "boolean", "enum", "bitmask")
NAME_RE = re.compile(r"[0-9A-Z_]+(\$\{i\}[0-9A-Z_]*)?")
SHORT_MAX = 70
NAME_MAX = 16
# validation/module_schema.yaml @ 07967c0d: the allowed units
UNITS = (
    '%', 'Hz', '1/s', 'mAh',
    'rad', '%/rad', 'rad/s', 'rad/s^2', '%/rad/s', 'rad s^2/m', 'rad s/m',
    'bit/s', 'B/s', 'MiB',
    'deg', 'deg*1e7', 'deg/s', 'deg/s^2',
    'celcius', 'gauss', 'gauss/s', 'mgauss', 'mgauss^2',
    'hPa', 'kg', 'kg/m^2', 'kg m^2', 'kg/m^3',
    'mm', 'm', 'm/s', 'm^2', 'm/s^2', 'm/s^3', 'm/s^2/sqrt(Hz)', 'm/s/rad', 'g0',
    'Ohm', 'V', 'A',
    'us', 'ms', 's',
    'S', 'A/%', '(m/s^2)^2', 'm/m', 'tan(rad)^2', '(m/s)^2', 'm/rad',
    'm/s^3/sqrt(Hz)', 'm/s/sqrt(Hz)', 's/(1000*PWM)', '%m/s', 'min', 'us/C',
    'N/(m/s)', 'Nm/(rad/s)', 'Nm', 'N',
    'rpm',
    'normalized_thrust/s', 'normalized_thrust', 'norm', 'SD', 'dBHz',
    '1/s/sqrt(Hz)', 'liters',
)


def _is_number(v) -> bool:   # Cerberus' number/integer exclude bool
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def validate(doc, source: str = "module.yaml") -> list[str]:
    """All violations as "<source>: [parameter NAME: ]<rule>: <detail>" (empty list: valid)."""
    errs: list[str] = []

    def err(where: str, rule: str, detail: str) -> None:
        errs.append(f"{source}: {where + ': ' if where else ''}{rule}: {detail}")

    if not isinstance(doc, dict):
        err("", "document", "the top level must be a mapping")
        return errs
    for k in sorted(set(doc) - TOP_KEYS, key=str):
        err("", "unknown key", f"'{k}' is not a key of PX4's module schema")
    for k in sorted(set(doc) & UNSUPPORTED_SECTIONS):
        err("", "unsupported section", f"'{k}' is not checked by this validator (parameters only)")
    if "module_name" not in doc:
        err("", "module_name", "required")
    elif not isinstance(doc["module_name"], str):
        err("", "module_name", "must be a string")
    if "parameters" not in doc:
        return errs
    groups = doc["parameters"]
    if not isinstance(groups, list) or not groups:
        err("", "parameters", "must be a list of at least one group")
        return errs
    seen: dict[str, str] = {}
    for gi, group in enumerate(groups):
        gwhere = f"parameter group {gi}"
        if not isinstance(group, dict):
            err(gwhere, "group", "must be a mapping of group and definitions")
            continue
        for k in sorted(set(group) - GROUP_KEYS, key=str):
            err(gwhere, "unknown key", f"'{k}'")
        if "group" not in group:
            err(gwhere, "group", "required")
        elif not isinstance(group["group"], str):
            err(gwhere, "group", "must be a string")
        defs = group.get("definitions", {})
        if not isinstance(defs, dict):
            err(gwhere, "definitions", "must be a mapping of parameter names to definitions")
            continue
        for name, p in defs.items():
            _validate_param(name, p, err, seen)
    return errs


def _validate_param(name, p, err, seen: dict) -> None:
    where = f"parameter {name}"
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        err(where, "name", r"must match [0-9A-Z_]+(\$\{i\}[0-9A-Z_]*)? (schema)")
    if not isinstance(p, dict):
        err(where, "definition", "must be a mapping")
        return
    for k in sorted(set(p) - DEFINITION_KEYS, key=str):
        err(where, "unknown key", f"'{k}' is not a key of a parameter definition (schema)")

    # description
    d = p.get("description")
    if d is None:
        err(where, "description", "required (schema)")
    elif not isinstance(d, dict):
        err(where, "description", "must be a mapping of short and long (schema)")
    else:
        for k in sorted(set(d) - {"short", "long"}, key=str):
            err(where, "unknown key", f"'description.{k}' (schema)")
        short = d.get("short")
        if short is None:
            err(where, "description.short", "required (schema)")
        elif not isinstance(short, str):
            err(where, "description.short", "must be a string (schema)")
        else:
            if len(short) > SHORT_MAX:
                err(where, "description.short", f"{len(short)} characters, at most {SHORT_MAX} (schema maxlength)")
            if not re.match(r"[^\n]+$", short):
                err(where, "description.short", "must be one non-empty line (schema regex [^\\n]+)")
        if "long" in d and not isinstance(d["long"], str):
            err(where, "description.long", "must be a string (schema)")

    # type
    ptype = p.get("type")
    if ptype is None:
        err(where, "type", "required (schema)")
    elif ptype not in TYPES:
        err(where, "type", f"'{ptype}' is not one of {', '.join(TYPES)} (schema allowed)")

    for k in ("min", "max", "decimal", "increment"):
        if k in p and not _is_number(p[k]):
            err(where, k, f"must be a number, is {p[k]!r} (schema)")
    if "unit" in p and p["unit"] not in UNITS:
        err(where, "unit", f"{p['unit']!r} is not an allowed unit (schema allowed)")
    for k in ("bit", "values"):
        if k in p:
            v = p[k]
            if not isinstance(v, dict) or not v:
                err(where, k, "must be a mapping of integers to descriptions (schema)")
                continue
            for code, text in v.items():
                if not _is_int(code):
                    err(where, k, f"key {code!r} is not an integer (schema keyschema)")
                if not isinstance(text, str):
                    err(where, k, f"{code}: description must be a string (schema valueschema)")
                elif not text.strip():
                    err(where, k, f"{code}: empty description (srcparser Validate)")
    if "category" in p and p["category"] not in ("Developer", "System"):
        err(where, "category", f"{p['category']!r} is not Developer or System (schema allowed)")
    for k in ("volatile", "reboot_required", "requires_ethernet"):
        if k in p and not isinstance(p[k], bool):
            err(where, k, f"must be a boolean, is {p[k]!r} (schema)")
    num = p.get("num_instances", 1)
    if "num_instances" in p and (not _is_int(num) or num < 1):
        err(where, "num_instances", f"must be an integer >= 1, is {num!r} (schema)")
        num = 1
    for k in ("instance_start", "instance_start_label"):
        if k in p and not _is_int(p[k]):
            err(where, k, f"must be an integer, is {p[k]!r} (schema)")

    # default (schema: required, boolean/number/list)
    if "default" not in p:
        err(where, "default", "required (schema)")
        defaults = []
    else:
        dv = p["default"]
        if isinstance(dv, list):
            if not dv:
                err(where, "default", "an empty list (schema minlength 1)")
            elif _is_int(num) and len(dv) != num:
                err(where, "default", f"a list of {len(dv)} values for num_instances = {num} (generate_params)")
            defaults = dv
        else:
            defaults = [dv]
        for v in defaults:
            if not (isinstance(v, bool) or _is_number(v)):
                err(where, "default", f"{v!r} is not a boolean or a number (schema, srcparser Validate)")
            elif ptype in ("int32", "boolean", "enum", "bitmask") and not (isinstance(v, bool) or _is_int(v)):
                err(where, "default", f"{v!r} is not an integer for a {ptype} parameter (PARAM_DEFINE_INT32)")

    # srcparser Validate(): names, duplicates, min <= default <= max, bitmask bits
    start = p.get("instance_start", 0) if _is_int(p.get("instance_start", 0)) else 0
    names = ([name.replace("${i}", str(i + start)) for i in range(num if _is_int(num) else 1)]
             if isinstance(name, str) else [])
    for n in names:
        if len(n) > NAME_MAX:
            err(where, "name length", f"'{n}' has {len(n)} characters, at most {NAME_MAX} (srcparser Validate)")
        if n in seen:
            err(where, "duplicate", f"'{n}' is defined twice (srcparser Validate)")
        seen[n] = name
    lo, hi = p.get("min"), p.get("max")
    for v in defaults:
        if not _is_number(v) and not isinstance(v, bool):
            continue
        if _is_number(lo) and float(v) < float(lo):
            err(where, "default < min", f"default {v} is smaller than min {lo} (srcparser Validate)")
        if _is_number(hi) and float(v) > float(hi):
            err(where, "default > max", f"default {v} is larger than max {hi} (srcparser Validate)")
    if ptype == "enum":
        values = p.get("values")
        if values is None:
            err(where, "values", "an enum needs values (generate_params reads them)")
        elif isinstance(values, dict):
            for v in defaults:
                if (isinstance(v, bool) or _is_int(v)) and int(v) not in values:
                    err(where, "enum default", f"[stand-in] default {v} is not one of the values {sorted(values, key=str)}")
    if ptype == "boolean":
        for v in defaults:
            if _is_number(v) and v not in (0, 1):
                err(where, "boolean default", f"[stand-in] default {v} is not 0 or 1")
    if ptype == "bitmask" and isinstance(p.get("bit"), dict):
        if not (_is_number(lo) and _is_number(hi)):
            err(where, "bit", "a bitmask needs min and max to check its bits against (srcparser Validate)")
        else:
            for b in p["bit"]:
                if _is_int(b) and not int(lo) <= 2 ** b <= int(hi):
                    err(where, "bit", f"bit {b} (value {2 ** b}) is outside [min, max] = [{lo}, {hi}] (srcparser Validate)")


def validate_file(path: Path) -> list[str]:
    path = Path(path)
    try:
        doc = load(path.read_text())
    except YamlError as e:
        return [f"{path}: YAML: {e}"]
    return validate(doc, str(path))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(__doc__.splitlines()[0] + "\nusage: validate_module_yaml.py module.yaml [...]", file=sys.stderr)
        return 2
    errs = [e for a in args for e in validate_file(Path(a))]
    for e in errs:
        print(e, file=sys.stderr)
    return 1 if errs else 0


if __name__ == "__main__":
    sys.exit(main())
