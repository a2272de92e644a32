"""A scene's ``force`` with its objects' ``force`` methods inlined: one function, no call
per object (in CPython a call costs about what a short force law does).

The function is made from the objects' own methods, not written again: each method's
source is parsed (:mod:`ast`), ``self`` becomes ``_oK = self.oK``, its locals a prefix,
each ``return E`` becomes ``_fK = E`` (the rest of the method in the branch that does
not return), and the bodies follow one another, then ``return _f0 + _f1 + …`` — the
same additions in the same order as :class:`~hapticd.control.scene.Scene`'s written-out
``force``, so the two agree bit for bit (tests/test_scene_laws.py). The result is a
subclass of the scene's class with only ``force`` replaced: its batch form, its state
and the compiled engine (numba compiles the generated method as it compiles any other)
are the scene's. A method this cannot inline (not ``force(self, x, v)``, a name its
module means differently from another's) leaves the scene as it is.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from typing import Any

__all__ = ["inlined"]

_CLASSES: dict[tuple, type | None] = {}  # (scene class, object classes) -> generated


def inlined(scene: Any) -> Any:
    """``scene`` as an instance of its inlined class (the same objects), or ``scene``."""
    kinds = tuple(type(o) for o in scene.objects())
    key = (type(scene), kinds)
    cls = _CLASSES.get(key)
    if key not in _CLASSES:
        cls = _CLASSES[key] = _make_class(type(scene), kinds)
    if cls is None:
        return scene
    out = object.__new__(cls)
    vars(out).update(vars(scene))
    return out


class _Self(ast.NodeTransformer):
    """``self`` -> ``_oK`` (``self.oK``, read once); a local ``name`` -> ``_K_name``."""

    def __init__(self, k: int, local: set[str]):
        self.k, self.local = k, local

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id == "self":  # _oK = self.oK, once, at the top
            return ast.copy_location(ast.Name(f"_o{self.k}", node.ctx), node)
        if node.id in self.local:
            return ast.copy_location(ast.Name(f"_{self.k}_{node.id}", node.ctx), node)
        return node


def _returns(stmts: list[ast.stmt]) -> bool:
    """The block always returns."""
    if not stmts:
        return False
    last = stmts[-1]
    if isinstance(last, ast.Return):
        return True
    return isinstance(last, ast.If) and _returns(last.body) and _returns(last.orelse)


def _lower(stmts: list[ast.stmt], target: str) -> list[ast.stmt]:
    """The block with each ``return E`` as ``target = E``, what follows a branch that
    returns moved into the other branch."""
    out: list[ast.stmt] = []
    for i, st in enumerate(stmts):
        if isinstance(st, ast.Return):
            value = st.value if st.value is not None else ast.Constant(None)
            out.append(ast.Assign([ast.Name(target, ast.Store())], value))
            return out
        if isinstance(st, ast.If) and (_returns(st.body) or _returns(st.orelse)):
            rest = stmts[i + 1:]
            body = st.body if _returns(st.body) else st.body + rest
            orelse = st.orelse if _returns(st.orelse) else st.orelse + rest
            out.append(ast.If(st.test, _lower(body, target), _lower(orelse, target) or
                              [ast.Pass()]))
            return out
        if isinstance(st, ast.If):
            out.append(ast.If(st.test, _lower(st.body, target),
                              _lower(st.orelse, target)))
            continue
        if any(isinstance(n, ast.Return) for n in ast.walk(st)):
            raise ValueError("a return inside a loop or a with")
        out.append(st)
    return out


def _body(fn: Any, k: int) -> tuple[list[ast.stmt], dict[str, Any]]:
    """The statements of object ``k``'s ``force`` and the globals they read."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    func = tree.body[0]
    if not isinstance(func, ast.FunctionDef) or \
            [a.arg for a in func.args.args] != ["self", "x", "v"]:
        raise ValueError(f"{fn.__qualname__} is not force(self, x, v)")
    stored = {n.id for n in ast.walk(func) if isinstance(n, ast.Name)
              and isinstance(n.ctx, ast.Store)}
    if stored & {"x", "v", "self"}:
        raise ValueError(f"{fn.__qualname__} assigns to its arguments")
    local = stored
    used = {n.id for n in ast.walk(func) if isinstance(n, ast.Name)} - local - \
        {"x", "v", "self"}
    body = [_Self(k, local).visit(st) for st in func.body]
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    return _lower(body, f"_f{k}"), {name: fn.__globals__[name] for name in used
                                    if name in fn.__globals__}


def _make_class(scene_cls: type, kinds: tuple[type, ...]) -> type | None:
    try:
        stmts: list[ast.stmt] = []
        names: dict[str, Any] = {}
        for k, cls in enumerate(kinds):
            stmts.append(ast.Assign([ast.Name(f"_o{k}", ast.Store())],
                                    ast.Attribute(ast.Name("self", ast.Load()), f"o{k}",
                                                  ast.Load())))
            body, used = _body(cls.force, k)
            for name, value in used.items():
                if names.setdefault(name, value) is not value:
                    raise ValueError(f"{name} means two things")
            stmts += body
        total: ast.expr = ast.Name("_f0", ast.Load())
        for k in range(1, len(kinds)):  # ((f0 + f1) + f2) + ...: Scene.force's order
            total = ast.BinOp(total, ast.Add(), ast.Name(f"_f{k}", ast.Load()))
        args = ast.arguments(posonlyargs=[], args=[ast.arg("self"), ast.arg("x"),
                                                   ast.arg("v")],
                             kwonlyargs=[], kw_defaults=[], defaults=[])
        func = ast.FunctionDef("force", args, stmts + [ast.Return(total)], [], None)
        module = ast.fix_missing_locations(ast.Module([func], []))
        label = "+".join(c.__name__ for c in kinds)
        code = compile(module, f"<scene {label}>", "exec")
    except (OSError, TypeError, ValueError, SyntaxError):
        return None
    namespace: dict[str, Any] = dict(names)
    exec(code, namespace)
    force = namespace["force"]
    force.__qualname__ = f"{scene_cls.__name__}Inlined.force"
    force.__module__ = __name__
    force.__doc__ = f"The forces of {label}, inlined (scene_inline)."
    return type(f"{scene_cls.__name__}Inlined", (scene_cls,),
                {"force": force, "__module__": __name__, "kinds": label})
