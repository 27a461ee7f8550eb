"""Write the key tables of ``docs/json.md`` from the JSON Schemas in ``docs/schemas/``.

Developer tool, not part of the ``choreo`` package. Run from the repository root::

    python tools/json_tables.py          # rewrites the tables in docs/json.md
    python tools/json_tables.py --check  # exit 1 if a table differs from its schema

Each ``<command>.schema.json`` (JSON Schema draft 2020-12) is the shape of ``choreo <command> --json``;
its ``description``\\ s and the ``x-unit`` annotation of each key are the table's meaning and unit
column. ``docs/json.md`` holds, per command, a block between ``<!-- shape: COMMAND -->`` and
``<!-- /shape -->`` that this tool owns; the prose around the blocks is written by hand.
tests/test_json_shapes.py fails when a block is stale (edit the schema, then run this tool).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ROOT / "docs" / "schemas"
DOC = ROOT / "docs" / "json.md"
BLOCK = re.compile(r"(<!-- shape: (?P<name>[a-z-]+) -->\n)(?P<body>.*?)(<!-- /shape -->)", re.S)


def schemas() -> dict[str, dict[str, Any]]:
    """Every schema by command name (``dance`` for ``dance.schema.json``)."""
    return {p.name.removesuffix(".schema.json"): json.loads(p.read_text(encoding="utf-8"))
            for p in sorted(SCHEMAS.glob("*.schema.json"))}


def _type_name(node: dict[str, Any]) -> str:
    if "const" in node:
        return f'`"{node["const"]}"`'
    kinds = node.get("type", "any")
    kinds = [kinds] if isinstance(kinds, str) else list(kinds)
    nullable = "null" in kinds
    kinds = [k for k in kinds if k != "null"] or ["null"]
    words = []
    for kind in kinds:
        if kind == "array":
            items = node.get("items", {})
            inner = items.get("type", "any")
            inner = "objects" if inner == "object" else "arrays" if inner == "array" else f"{inner}s"
            words.append(f"array of {inner}")
        elif kind == "object" and isinstance(node.get("additionalProperties"), dict) and not node.get("properties"):
            value = node["additionalProperties"]
            key = node.get("x-key", "key")
            words.append(f"object: {key} → {_type_name(value)}")
        else:
            words.append(kind)
    text = " or ".join(words)
    if "enum" in node:
        text += " (" + ", ".join(f"`{json.dumps(v)}`" for v in node["enum"]) + ")"
    return text + (" or null" if nullable else "")


class _Rows:
    """The rows (key, type, unit, meaning) of one shape; a ``$ref`` met again is one row naming the first."""

    def __init__(self, schema: dict[str, Any]) -> None:
        self.defs = schema.get("$defs", {})
        self.seen: dict[str, str] = {}
        self.rows: list[tuple[str, str, str, str]] = []

    def resolve(self, node: dict[str, Any]) -> tuple[dict[str, Any], str | None]:
        if "$ref" not in node:
            return node, None
        name = node["$ref"].rsplit("/", 1)[-1]
        return {**self.defs[name], **{k: v for k, v in node.items() if k != "$ref"}}, name

    def walk(self, node: dict[str, Any], path: str, required: bool = True) -> None:
        node, ref = self.resolve(node)
        meaning = node.get("description", "")
        if ref is not None and ref in self.seen:
            self.add(path, node, required, f"{meaning} Keys as `{self.seen[ref]}`.".strip())
            return
        if ref is not None:
            self.seen[ref] = path
        kind = node.get("type")
        kinds = [kind] if isinstance(kind, str) else list(kind or [])
        if path and not (path.endswith("[]") and "object" in kinds):
            self.add(path, node, required, meaning)
        if "array" in kinds and isinstance(node.get("items"), dict):
            items, _ = self.resolve(node["items"])
            if "object" in ([items.get("type")] if isinstance(items.get("type"), str) else items.get("type", [])):
                self.walk(node["items"], f"{path}[]")
        if "object" in kinds:
            needed = set(node.get("required", ()))
            for key, child in node.get("properties", {}).items():
                self.walk(child, f"{path}.{key}" if path else key, key in needed)
            extra = node.get("additionalProperties")
            if isinstance(extra, dict) and (node.get("properties") or self.resolve(extra)[0].get("properties")):
                key = extra.get("x-key") or node.get("x-key", "key")
                self.walk(extra, f"{path}.<{key}>" if path else f"<{key}>")

    def add(self, path: str, node: dict[str, Any], required: bool, meaning: str) -> None:
        if not required:
            meaning = f"*optional:* {meaning}"
        self.rows.append((f"`{path}`", _type_name(node), node.get("x-unit", ""), meaning))


def _table(schema: dict[str, Any], node: dict[str, Any]) -> str:
    rows = _Rows(schema)
    rows.walk(node, "")
    lines = ["| key | type | unit | meaning |", "|---|---|---|---|"]
    for row in rows.rows:
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |")
    return "\n".join(lines) + "\n"


def render(schema: dict[str, Any]) -> str:
    """The block of one command: its description, then a table per shape (each ``oneOf`` alternative)."""
    out = [schema.get("description", "") + "\n"]
    if "oneOf" in schema:
        for alternative in schema["oneOf"]:
            node = schema["$defs"][alternative["$ref"].rsplit("/", 1)[-1]]
            out.append(f"\n**{node.get('title', '')}**: {node.get('description', '')}\n\n")
            out.append(_table(schema, {**node, "description": ""}))
    else:
        out.append("\n" + _table(schema, schema))
    return "".join(out)


def rendered_doc(text: str, shapes: dict[str, dict[str, Any]]) -> str:
    """``text`` (docs/json.md) with every block rewritten from ``shapes``; KeyError for a block with no schema."""
    return BLOCK.sub(lambda m: m.group(1) + render(shapes[m.group("name")]) + m.group(4), text)


def blocks(text: str) -> list[str]:
    """The commands that ``text`` has a block for, in order."""
    return [m.group("name") for m in BLOCK.finditer(text)]


def main(argv: list[str]) -> int:
    text = DOC.read_text(encoding="utf-8")
    new = rendered_doc(text, schemas())
    if "--check" in argv:
        if new != text:
            print(f"{DOC} is stale; run python tools/json_tables.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
