"""The stubs of the native module (``skidsim/_native.pyi``, shipped in the package) against the
module itself: the same names at the top and in every class, and the same parameters wherever
the module tells its signatures."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
from typing import Any, Dict, Iterator, List, Tuple

import skidsim
from skidsim import _native

STUB = Path(skidsim.__file__).with_name("_native.pyi")


def _public(name: str) -> bool:
    return not name.startswith("_") or name == "__match_args__"


def _members(body: List[ast.stmt]) -> Dict[str, ast.stmt]:
    """The names a stub's module or class body declares."""
    out: Dict[str, ast.stmt] = {}
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
    return out


def _classes(body: List[ast.stmt], runtime: Any,
             path: str) -> Iterator[Tuple[str, ast.ClassDef, Any]]:
    for name, node in _members(body).items():
        if isinstance(node, ast.ClassDef):
            cls = getattr(runtime, name)
            yield f"{path}{name}", node, cls
            yield from _classes(node.body, cls, f"{path}{name}.")


def _tree() -> ast.Module:
    return ast.parse(STUB.read_text(), filename=str(STUB))


def test_the_stub_is_in_the_package_beside_the_module() -> None:
    assert STUB.is_file() and (STUB.parent / "py.typed").is_file()


def test_the_stub_declares_every_name_of_the_module_and_no_other() -> None:
    declared = {n for n in _members(_tree().body) if _public(n)}
    assert declared == {n for n in dir(_native) if _public(n)}


def test_every_class_of_the_stub_declares_the_members_of_the_class() -> None:
    classes = list(_classes(_tree().body, _native, ""))
    assert len(classes) > 40
    for path, node, cls in classes:
        declared = {n for n in _members(node.body) if _public(n)}
        assert declared == {n for n in vars(cls) if _public(n)}, path


def _parameters(node: ast.FunctionDef) -> List[str]:
    names = [a.arg for a in node.args.posonlyargs + node.args.args + node.args.kwonlyargs]
    names += [a.arg for a in (node.args.vararg, node.args.kwarg) if a is not None]
    return [n for n in names if n not in ("self", "cls")]


def test_the_signatures_of_the_stub_are_the_module_s() -> None:
    checked = 0
    scopes = [("", _tree(), _native)] + [(p, n, c) for p, n, c in
                                         _classes(_tree().body, _native, "")]
    for path, scope, runtime in scopes:
        for name, node in _members(scope.body).items():
            if not isinstance(node, ast.FunctionDef) or any(
                    isinstance(d, ast.Name) and d.id == "property" for d in node.decorator_list):
                continue
            target = runtime if name == "__new__" else getattr(runtime, name)
            try:
                signature = inspect.signature(target)
            except (TypeError, ValueError):
                continue  # the module does not tell this one's signature
            got = [p for p in signature.parameters if p not in ("self", "cls", "$self")]
            assert got == _parameters(node), f"{path}.{name}"
            checked += 1
    assert checked > 60
