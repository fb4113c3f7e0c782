"""No module of rh5opt reads or writes another module's private attributes.

An AST scan of every module of the package: ``obj._name`` where ``obj`` is not ``self``,
``cls`` or ``super()`` and ``_name`` is not defined in the same module (as a function,
class, ``self.``/``cls.`` attribute, argument or assigned name), and ``from m import _name``,
are reads across a module boundary; what another module needs is a public method or
property of its owner. Names that are public API despite the underscore (``os._exit``,
namedtuple's ``_replace``/``_asdict``/``_fields``, ctypes' ``_fields_``) are allowed.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rh5opt"
PUBLIC_DESPITE_UNDERSCORE = {"_exit", "_replace", "_asdict", "_fields", "_make", "_fields_",
                             "_pack_", "_anonymous_"}


def _defined_names(tree: ast.AST) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in ("self", "cls"):
            names.add(node.attr)
        elif isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, ast.arg):
            names.add(node.arg)
        elif isinstance(node, ast.keyword) and node.arg:
            names.add(node.arg)
    return names


def private_reach_ins(source: str, where: str) -> list[str]:
    """The cross-module private reads/writes in one module's source, as ``where:line: code``."""
    tree = ast.parse(source)
    defined = _defined_names(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            name = node.attr
            if not name.startswith("_") or name.startswith("__") or name in PUBLIC_DESPITE_UNDERSCORE:
                continue
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) \
                    and owner.func.id == "super":
                continue
            if name in defined:
                continue
            found.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append(f"{where}:{node.lineno}: from {node.module} import {alias.name}")
    return found


def test_no_module_reaches_into_another_modules_private_attributes():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        found += private_reach_ins(path.read_text(encoding="utf-8"),
                                   str(path.relative_to(PACKAGE.parent)))
    assert not found, "\n".join(found)


def test_the_scan_finds_a_planted_reach_in():
    planted = ("from rh5opt.solvers.ddp import _ForwardFailure\n"
               "def f(solver, ev):\n    solver._calc_diff()\n    ev._nq = 3\n"
               "class A:\n    def g(self, other):\n        self._x = 1\n        return other._x\n")
    found = private_reach_ins(planted, "planted.py")
    assert sorted(f.split(": ", 1)[1] for f in found) == sorted(
        ["from rh5opt.solvers.ddp import _ForwardFailure", "solver._calc_diff", "ev._nq"])
