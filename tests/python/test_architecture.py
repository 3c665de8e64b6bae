"""The house rules of docs/architecture.md, checked on the source tree: no two Rust files import
each other (directly or around a loop), each crate depends only on the crates below it, and the
product (drema-sim) never reaches the reference suite (drema-tasks)."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("module_graph", ROOT / "scripts" / "module_graph.py")
module_graph = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module_graph)


def test_the_tree_keeps_the_house_rules():
    assert module_graph.problems() == []


def test_a_loop_between_files_is_found():
    graph = {"a.rs": {"b.rs"}, "b.rs": {"c.rs"}, "c.rs": {"a.rs"}, "d.rs": {"a.rs"}}
    assert module_graph.cycles(graph) == [["a.rs", "b.rs", "c.rs"]]
    assert module_graph.cycles({"a.rs": {"b.rs"}, "b.rs": set()}) == []


def test_paths_resolve_to_the_file_that_defines_them():
    refs = module_graph.references(
        "use crate::world::{WorldModel, ROBOT_LABEL};\n"
        "use super::options::*;\n"
        "// crate::tasks in a comment is not an import\n"
        'let p = "package://x"; // crate::quality\n'
        "fn f() { crate::execute::run(); }\n",
        ("imagine", "generate"),
    )
    assert any(r[:1] == ("world",) for r in refs)
    assert ("imagine", "options") in refs
    assert ("execute", "run") in refs
    assert not any(r[0] in ("tasks", "quality") for r in refs)


def test_the_product_never_names_the_reference_suite():
    for path in (ROOT / "crates" / "drema-sim" / "src").rglob("*.rs"):
        text = path.read_text()
        assert not re.search(r"\bdrema_tasks\b", text), path
