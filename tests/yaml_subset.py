"""A reader for the block-style YAML subset the compose file uses (not a test module).

Mappings and sequences by indentation, ``- item`` lists, flow lists of scalars
(``["a", "b"]``), single/double-quoted and plain scalars, ``#`` comments, empty values.
Anchors, multi-line scalars and flow mappings are rejected, so the file stays in a form
this reader (and any YAML parser) agrees on. Lets the tests check the compose file's
structure without a YAML dependency.
"""

from __future__ import annotations

import json
import re
from typing import Any

__all__ = ["YamlSubsetError", "load"]


class YamlSubsetError(ValueError):
    """The text is outside the supported subset (message has the line number)."""


def _strip_comment(line: str) -> str:
    out, quote = [], ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            break
        out.append(ch)
    return "".join(out).rstrip()


def _scalar(text: str, lineno: int) -> Any:
    text = text.strip()
    if text == "":
        return None
    if text[0] in "&*!|>{":
        raise YamlSubsetError(f"line {lineno}: unsupported YAML construct {text!r}")
    if text.startswith("["):
        if not text.endswith("]"):
            raise YamlSubsetError(f"line {lineno}: unterminated flow list")
        inner = text[1:-1].strip()
        if not inner:
            return []
        items = re.findall(r"""\s*("(?:[^"\\]|\\.)*"|'[^']*'|[^,]+)\s*(?:,|$)""", inner)
        return [_scalar(i, lineno) for i in items]
    if text.startswith('"'):
        return json.loads(text)
    if text.startswith("'"):
        if not text.endswith("'"):
            raise YamlSubsetError(f"line {lineno}: unterminated quote")
        return text[1:-1].replace("''", "'")
    if text in ("true", "false"):
        return text == "true"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    return text


def load(text: str) -> Any:
    """Parse ``text``; raises :class:`YamlSubsetError` outside the subset."""
    lines = []
    for n, raw in enumerate(text.splitlines(), 1):
        if "\t" in raw[: len(raw) - len(raw.lstrip())]:
            raise YamlSubsetError(f"line {n}: tab in indentation")
        line = _strip_comment(raw)
        if line.strip():
            lines.append((n, len(line) - len(line.lstrip()), line.strip()))
    value, pos = _block(lines, 0, 0)
    if pos != len(lines):
        raise YamlSubsetError(f"line {lines[pos][0]}: bad indentation")
    return value


def _block(lines: list[tuple[int, int, str]], pos: int, indent: int) -> tuple[Any, int]:
    if pos >= len(lines):
        return None, pos
    is_list = lines[pos][2].startswith("- ") or lines[pos][2] == "-"
    result: Any = [] if is_list else {}
    while pos < len(lines):
        n, ind, content = lines[pos]
        if ind < indent:
            break
        if ind > indent:
            raise YamlSubsetError(f"line {n}: unexpected indentation")
        if is_list:
            if not content.startswith("-"):
                raise YamlSubsetError(f"line {n}: expected '- item'")
            item = content[1:].strip()
            pos += 1
            if item and not re.match(r"[A-Za-z0-9_.-]+:( |$)", item):
                result.append(_scalar(item, n))
            elif not item:
                value, pos = _block(lines, pos, _child_indent(lines, pos, ind))
                result.append(value)
            else:
                raise YamlSubsetError(f"line {n}: mappings inside lists are not supported")
            continue
        key, sep, rest = content.partition(":")
        if not sep or not key or (rest and not rest.startswith(" ")):
            raise YamlSubsetError(f"line {n}: expected 'key: value'")
        key = key.strip().strip("\"'")
        if key in result:
            raise YamlSubsetError(f"line {n}: duplicate key {key!r}")
        pos += 1
        if rest.strip():
            result[key] = _scalar(rest, n)
        elif pos < len(lines) and lines[pos][1] > ind:
            result[key], pos = _block(lines, pos, lines[pos][1])
        elif pos < len(lines) and lines[pos][1] == ind and lines[pos][2].startswith("- "):
            result[key], pos = _block(lines, pos, ind)
        else:
            result[key] = None
    return result, pos


def _child_indent(lines: list[tuple[int, int, str]], pos: int, parent: int) -> int:
    if pos < len(lines) and lines[pos][1] > parent:
        return lines[pos][1]
    raise YamlSubsetError(f"line {lines[pos - 1][0]}: empty list item")
