"""The workspace packages depend on each other one way, and say so: every import of another
workspace package (at module level or inside a function) is an exec_depend in the importing
package's package.xml, the declared graph has no cycle (colcon refuses one), and what runs in
the graph never imports the simulator's package (its offline tools may: they drive the world)."""
import ast
import xml.etree.ElementTree as ET
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "ros_ws" / "src"
PACKAGES = sorted(p.parent.name for p in SRC.glob("*/package.xml"))


def imported_packages(module: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(module.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & set(PACKAGES)


def modules(pkg: str):
    return sorted((SRC / pkg / pkg).rglob("*.py"))


def declared(pkg: str) -> set[str]:
    root = ET.parse(SRC / pkg / "package.xml").getroot()
    return {e.text.strip() for e in root.iter("exec_depend")} & set(PACKAGES)


def test_every_cross_package_import_is_declared():
    missing = {}
    for pkg in PACKAGES:
        for m in modules(pkg):
            for dep in imported_packages(m) - {pkg} - declared(pkg):
                missing.setdefault(f"{pkg} -> {dep}", []).append(str(m.relative_to(SRC)))
    assert not missing, missing


def test_the_declared_dependencies_have_no_cycle():
    graph = {p: declared(p) for p in PACKAGES}
    done, path = set(), []

    def visit(p):
        if p in path:
            raise AssertionError(f"dependency cycle: {' -> '.join(path[path.index(p):] + [p])}")
        if p in done:
            return
        path.append(p)
        for d in sorted(graph[p]):
            visit(d)
        path.pop()
        done.add(p)

    for p in PACKAGES:
        visit(p)


def test_graph_modules_never_import_the_simulator_package():
    bad = [str(m.relative_to(SRC)) for pkg in PACKAGES if pkg != "sim_bridge"
           for m in modules(pkg) if "offline" not in m.relative_to(SRC / pkg / pkg).parts
           and "sim_bridge" in imported_packages(m)]
    assert not bad, bad
