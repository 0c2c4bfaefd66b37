"""pymavlink is imported only by the MAVLink edge: ``pmpc_offboard/link/`` (and the simulator's)."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _pymavlink_imports(path: pathlib.Path) -> list[int]:
    """Return the line numbers of every import of pymavlink (module level or inside a function)."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        if any(n == "pymavlink" or n.startswith("pymavlink.") for n in names):
            lines.append(node.lineno)
    return lines


def test_only_link_imports_pymavlink_in_the_product_package() -> None:
    product = ROOT / "pmpc_offboard"
    link = product / "link"
    offenders = {str(p.relative_to(ROOT)): n for p in sorted(product.rglob("*.py"))
                 if link not in p.parents and (n := _pymavlink_imports(p))}
    assert offenders == {}
    # and the check sees an import where there is one
    assert _pymavlink_imports(link / "codec.py")
