"""The file-level import graph of drema's Rust crates, and the rules docs/architecture.md states.

Every `.rs` file under `crates/<crate>/src` is one node; an edge A → B means A names an item of
B through `crate::…`, `super::…` or `self::…` (in a `use` or inline). A path such as
`crate::imagine::GenerateOptions` is resolved to the deepest *file* module it reaches
(`imagine/mod.rs` here), so importing through a folder's re-exports counts as an edge to that
folder's `mod.rs`. Comments are ignored; `mod x;` declarations are not edges.

Run `python3 scripts/module_graph.py` for the cycles and the crate rules (exit 1 when one is
broken), or `--edges` to print the graph. tests/python/test_architecture.py runs the same checks.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parent.parent

# Which workspace crates each crate may depend on (normal dependencies; dev-dependencies are
# free, since tests may use the reference suite). docs/architecture.md has the same table.
ALLOWED = {
    "drema-core": set(),
    "drema-splat": {"drema-core"},
    "drema-sim": {"drema-core", "drema-splat"},
    "drema-tasks": {"drema-core", "drema-splat", "drema-sim"},
    "drema-cli": {"drema-core", "drema-splat", "drema-sim", "drema-tasks"},
    "drema-py": {"drema-core", "drema-splat", "drema-sim", "drema-tasks"},
}

_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_PATH = re.compile(rf"\b(crate|super|self)((?:::{_IDENT})*)(::\{{)?")
_GROUP_OPENS = re.compile(rf"\b(crate|super|self)(?:::{_IDENT})*::\{{")
_INLINE_MOD = re.compile(rf"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+{_IDENT}\s*\{{")


def module_of(src: Path, file: Path) -> tuple[str, ...]:
    """The module path of `file`: lib.rs or main.rs → (), a/b.rs or a/b/mod.rs → (a, b)."""
    parts = list(file.relative_to(src).with_suffix("").parts)
    if parts in (["lib"], ["main"]):
        return ()
    if parts[-1] == "mod":
        parts = parts[:-1]
    return tuple(parts)


def _strip_comments(text: str) -> list[str]:
    lines = []
    for line in text.splitlines():
        stripped = line.lstrip()
        if stripped.startswith("//"):
            lines.append("")
            continue
        # An inline comment after code (not inside a string such as "package://...").
        cut = re.search(r"\s//[ /!]", line)
        if cut and line[: cut.start()].count('"') % 2 == 0:
            line = line[: cut.start()]
        lines.append(line)
    return lines


def _group_items(line: str, start: int) -> list[str]:
    """The top-level names in `{a::b, c::{d, e}, f}` starting at `line[start] == '{'`."""
    depth, item, items = 0, "", []
    for ch in line[start:]:
        if ch == "{":
            depth += 1
            if depth == 1:
                continue
        elif ch == "}":
            depth -= 1
            if depth == 0:
                break
        if depth == 1 and ch == ",":
            items.append(item.strip())
            item = ""
        else:
            item += ch
    items.append(item.strip())
    return [i.split("::{")[0].split(" as ")[0].strip() for i in items if i.strip()]


def references(text: str, module: tuple[str, ...]) -> list[tuple[str, ...]]:
    """Module paths (absolute in the crate) that the file's code names."""
    lines = _strip_comments(text)
    # Multi-line `use crate::{ ... };` groups are joined onto one line first.
    joined, buf = [], ""
    for line in lines:
        if buf:
            buf += " " + line.strip()
            if ";" in line:
                joined.append(buf)
                buf = ""
            continue
        if _GROUP_OPENS.search(line) and line.count("{") > line.count("}"):
            buf = line
            continue
        joined.append(line)
    out = []
    inline = False
    for line in joined:
        if _INLINE_MOD.match(line):
            inline = True  # inside `mod tests { ... }`: `super` is the file's own module
        for m in _PATH.finditer(line):
            head, rest, group = m.group(1), m.group(2), m.group(3)
            if not rest and not group:
                continue
            if head == "crate":
                base: tuple[str, ...] = ()
            elif head == "self":
                base = module
            else:
                base = module if inline else module[:-1]
            path = base + tuple(p for p in rest.split("::") if p)
            if group:
                for item in _group_items(line, m.end() - 1):
                    out.append(path + tuple(p for p in item.split("::") if p and p != "*"))
            else:
                out.append(path)
    return out


def crate_graph(crate_dir: Path) -> dict[str, set[str]]:
    """File → files it imports from, within one crate (paths relative to the repository)."""
    src = crate_dir / "src"
    files = sorted(src.rglob("*.rs"))
    by_module = {module_of(src, f): f for f in files}
    graph: dict[str, set[str]] = {}
    for f in files:
        module = module_of(src, f)
        edges = set()
        for path in references(f.read_text(), module):
            for n in range(len(path), -1, -1):
                target = by_module.get(path[:n])
                if target is not None:
                    break
            if target is not None and target != f:
                edges.add(str(target.relative_to(ROOT)))
        graph[str(f.relative_to(ROOT))] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one file (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def crate_dependencies(crate_dir: Path) -> set[str]:
    """The workspace crates named in `[dependencies]` of the crate's Cargo.toml."""
    manifest = tomllib.loads((crate_dir / "Cargo.toml").read_text())
    return {name for name in manifest.get("dependencies", {}) if name.startswith("drema-")}


def crates() -> list[Path]:
    return sorted(p for p in (ROOT / "crates").iterdir() if (p / "Cargo.toml").exists())


def problems() -> list[str]:
    """Every broken rule, as a sentence."""
    out = []
    for crate in crates():
        name = crate.name
        for component in cycles(crate_graph(crate)):
            out.append(f"{name}: files import each other: {' ↔ '.join(component)}")
        allowed = ALLOWED.get(name)
        if allowed is None:
            out.append(f"{name}: not in the crate table of scripts/module_graph.py")
            continue
        for dep in sorted(crate_dependencies(crate) - allowed):
            out.append(f"{name} depends on {dep}, which it may not (docs/architecture.md)")
    return out


def main() -> int:
    if "--edges" in sys.argv:
        for crate in crates():
            for f, edges in sorted(crate_graph(crate).items()):
                for e in sorted(edges):
                    print(f"{f} -> {e}")
        return 0
    found = problems()
    for p in found:
        print(p)
    if not found:
        print("no import cycles between files; every crate depends only on what it may")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
