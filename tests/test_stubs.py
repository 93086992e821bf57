"""`python/isotrack/_core.pyi` is true to the compiled module: the same names, members and
parameters (the stubs are what editors and type checkers see)."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import isotrack._core as core

STUB = Path(__file__).resolve().parents[1] / "python" / "isotrack" / "_core.pyi"
ALIASES = {"F32", "F64", "I32", "Grid"}


def _stub():
    tree = ast.parse(STUB.read_text())
    names, classes, functions = set(), {}, {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            classes[node.name] = {n.name: n for n in node.body if isinstance(n, ast.FunctionDef)}
        elif isinstance(node, ast.FunctionDef):
            functions[node.name] = node
        elif isinstance(node, ast.AnnAssign):
            names.add(node.target.id)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets)
    return names - ALIASES, classes, functions


def _params(fn: ast.FunctionDef) -> list[str]:
    return [a.arg for a in fn.args.args if a.arg not in ("self", "cls")]


def test_every_public_name_of_the_module_is_in_the_stub_and_back():
    names, classes, functions = _stub()
    module = {n for n in dir(core) if not n.startswith("__") or n == "__version__"}
    module -= {"_core"}
    assert names | set(classes) | set(functions) == module


def test_class_members_and_signatures_match():
    _, classes, functions = _stub()
    for cname, members in classes.items():
        cls = getattr(core, cname)
        real = {m for m in vars(cls) if not m.startswith("__")} | (
            {"__new__"} if "__new__" in members else set()) | (
            {"__len__"} if hasattr(cls, "__len__") and "__len__" in members else set())
        assert set(members) == real, cname
        for m, node in members.items():
            # pyo3 puts the constructor's signature on the class itself.
            obj = cls if m == "__new__" else getattr(cls, m)
            text = getattr(obj, "__text_signature__", None)
            if text:
                want = [p for p in inspect.signature(_callable(text)).parameters
                        if p not in ("self", "cls", "$self", "$cls", "type", "$type")]
                assert _params(node) == want, (cname, m)
    for fname, node in functions.items():
        text = getattr(core, fname).__text_signature__
        want = list(inspect.signature(_callable(text)).parameters)
        assert _params(node) == want, fname


def _callable(text_signature: str):
    """A dummy function with the given `__text_signature__` (for inspect.signature)."""
    src = "def f" + text_signature.replace("$", "") + ": pass"
    ns: dict = {}
    exec(src, ns)  # noqa: S102 -- text from the compiled module's own signature
    return ns["f"]
