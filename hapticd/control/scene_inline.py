"""A scene's ``force`` with its objects' ``force`` methods inlined and their constants
folded: one function, no call per object, no attribute load per constant.

In CPython a call, or an attribute load, costs about what one float operation does, and
a five-object scene's force is some thirty of them, so that is where its time went. The
function is made from the objects' own methods, not written again (each law is coded
once, in :mod:`hapticd.control.objects`): each method's source is parsed (:mod:`ast`);
``self.name`` that the method only reads (a constant: K, the position, the mass's step
coefficients) becomes the local ``_K_name``; ``self.name`` that it assigns (a state: the
virtual mass's y and ẏ) stays an attribute of ``_oK``, the object itself, so the object
keeps its state for its batch form, reset and the log; each ``return E`` becomes
``_fK = E`` (the rest of the method in the branch that does not return); the bodies
follow one another, then ``return _f0 + _f1 + …``: the same operations in the same
order as :class:`~hapticd.control.scene.Scene`'s written-out ``force``, so the two agree
bit for bit (tests/test_scene_laws.py).

Two forms come of it. The **class's** (one generated subclass of the scene's class per
sequence of object kinds) reads ``_oK = self.oK`` and unpacks the constants from one
float tuple ``self._c``: that is what the sweep's compiled engine compiles, once per
sequence of kinds whatever the values (``_c`` is a float tuple, a record's fields). The
**instance's** ``force``, which the Python tick calls, has each constant as a literal
and each ``_oK`` a closure variable (the class's template code with the values put in
its constants when the scene is built: no compiling, some µs), marked
``__compiled_as__`` the class's so that the engine compiles that one instead. A method
this cannot inline (not ``force(self, x, v)``, a constant that is not a float — a
profile's table —, a name two modules mean differently) leaves the scene as it is.
"""

from __future__ import annotations

import ast
import copy
import inspect
import textwrap
import types
from typing import Any

__all__ = ["inlined"]

# (scene class, object classes) -> (generated class, the literal form's template, each
# object's constants) or None
_CLASSES: dict[tuple, tuple | None] = {}


class _Parts:
    """The literal form's template, made once per generated class: the code of its
    ``force`` with a placeholder constant where each constant goes (``slots``: the
    placeholders' places among the code's constants, in the order of ``_c``), the
    globals the laws read and the objects that keep a state (closure variables)."""

    def __init__(self, code, slots, names, stateful):
        self.code, self.slots, self.names, self.stateful = code, slots, names, stateful


def inlined(scene: Any) -> Any:
    """``scene`` as an instance of its inlined class (the same objects), or ``scene``."""
    objects = scene.objects()
    key = (type(scene), tuple(type(o) for o in objects))
    if key not in _CLASSES:
        _CLASSES[key] = _make_class(*key)
    made = _CLASSES[key]
    if made is None:
        return scene
    cls, parts, constants = made
    values = tuple(getattr(o, name) for o, names in zip(objects, constants)
                   for name in names)
    if not all(type(value) is float for value in values):
        return scene
    # built by __init__ as the scene was (not its __dict__ copied: CPython specializes
    # the attribute loads of an instance whose attributes its __init__ set)
    out = cls(objects, scene.position)
    out._c = values
    out.force = _literal(cls, parts, values, objects)
    return out


def _literal(cls: type, parts: _Parts, values: tuple, objects: list) -> Any:
    """``cls.force`` for these values: each constant a literal (a LOAD_CONST where the
    class's reads ``self._c`` once and unpacks it), each object with a state a closure
    variable; the same operations in the same order, so bit for bit the class's. The
    template's code with the values put in its constants (no compiling: some µs). Marked
    ``__compiled_as__``: the sweep's compiled engine compiles the class's (whose record
    is the same for every value) instead of this one for each."""
    consts = list(parts.code.co_consts)
    for place, value in zip(parts.slots, values):
        consts[place] = value
    code = parts.code.replace(co_consts=tuple(consts))
    cells = tuple(types.CellType(objects[k]) for k in parts.stateful)
    force = types.FunctionType(code, parts.names, "force", None, cells)
    force.__qualname__ = f"{cls.__name__}.force (literal)"
    force.__compiled_as__ = cls.force
    return force


def _template(stmts: list[ast.stmt], constants: list[tuple[str, ...]], names: dict,
              stateful: list[int], label: str) -> _Parts | None:
    """The literal form's template of the body ``stmts`` (constants still names): each
    constant a distinct placeholder string, inside ``def make(_oK, …): def force(x, v)``
    so that each ``_oK`` is a closure variable; None where a placeholder did not come
    through as one constant of its own (the compiler folded it: not so in our laws)."""
    order = [f"_{k}_{c}" for k, cs in enumerate(constants) for c in cs]
    marks = {name: f"\0scene constant {i}" for i, name in enumerate(order)}

    class _Mark(ast.NodeTransformer):
        def visit_Name(self, node: ast.Name) -> ast.AST:
            if isinstance(node.ctx, ast.Load) and node.id in marks:
                return ast.copy_location(ast.Constant(marks[node.id]), node)
            return node

    body = [_Mark().visit(copy.deepcopy(st)) for st in stmts]
    args = ast.arguments(posonlyargs=[], args=[ast.arg("x"), ast.arg("v")], kwonlyargs=[],
                         kw_defaults=[], defaults=[])
    inner = ast.FunctionDef("force", args, body, [], None)
    outer_args = ast.arguments(posonlyargs=[], args=[ast.arg(f"_o{k}") for k in stateful],
                               kwonlyargs=[], kw_defaults=[], defaults=[])
    outer = ast.FunctionDef("make", outer_args,
                            [inner, ast.Return(ast.Name("force", ast.Load()))], [], None)
    module = compile(ast.fix_missing_locations(ast.Module([outer], [])),
                     f"<scene {label}, literal>", "exec")
    make = next(c for c in module.co_consts if isinstance(c, types.CodeType))
    code = next(c for c in make.co_consts if isinstance(c, types.CodeType))
    consts = list(code.co_consts)
    if code.co_freevars != tuple(f"_o{k}" for k in stateful) or \
            any(consts.count(m) != 1 for m in marks.values()):
        return None
    return _Parts(code, tuple(consts.index(marks[name]) for name in order), dict(names),
                  tuple(stateful))


class _Rename(ast.NodeTransformer):
    """Object ``k``'s method in the scene's: ``self.c`` (read only) -> ``_k_c``,
    ``self.s`` (assigned) -> ``_ok.s``, a local ``name`` -> ``_k_name``."""

    def __init__(self, k: int, local: set[str], state: set[str]):
        self.k, self.local, self.state = k, local, state
        self.constants: list[str] = []  # in the order first read

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        if isinstance(node.value, ast.Name) and node.value.id == "self":
            if node.attr in self.state:
                return ast.copy_location(ast.Attribute(ast.Name(f"_o{self.k}", ast.Load()),
                                                       node.attr, node.ctx), node)
            if node.attr not in self.constants:
                self.constants.append(node.attr)
            return ast.copy_location(ast.Name(f"_{self.k}_{node.attr}", ast.Load()), node)
        return self.generic_visit(node)

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id == "self":
            raise ValueError("self used other than as self.name")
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


def _body(fn: Any, k: int) -> tuple[list[ast.stmt], list[str], dict[str, Any], bool]:
    """Object ``k``'s ``force`` as statements of the scene's, its constants (the
    attributes it reads and never assigns), the globals it reads and whether it keeps a
    state (attributes it assigns, of ``_oK``)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    func = tree.body[0]
    if not isinstance(func, ast.FunctionDef) or \
            [a.arg for a in func.args.args] != ["self", "x", "v"]:
        raise ValueError(f"{fn.__qualname__} is not force(self, x, v)")
    local = {n.id for n in ast.walk(func) if isinstance(n, ast.Name)
             and isinstance(n.ctx, ast.Store)}
    if local & {"x", "v", "self"}:
        raise ValueError(f"{fn.__qualname__} assigns to its arguments")
    state = {n.attr for n in ast.walk(func) if isinstance(n, ast.Attribute)
             and isinstance(n.ctx, ast.Store)}
    used = {n.id for n in ast.walk(func) if isinstance(n, ast.Name)} - local - \
        {"x", "v", "self"}
    body = func.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    rename = _Rename(k, local, state)
    body = [rename.visit(st) for st in body]
    return _lower(body, f"_f{k}"), rename.constants, \
        {name: fn.__globals__[name] for name in used if name in fn.__globals__}, bool(state)


def _make_class(scene_cls: type, kinds: tuple[type, ...]) -> tuple | None:
    try:
        stmts: list[ast.stmt] = []
        names: dict[str, Any] = {}
        constants: list[tuple[str, ...]] = []
        stateful: list[int] = []
        for k, cls in enumerate(kinds):
            body, consts, used, state = _body(cls.force, k)
            for name, value in used.items():
                if names.setdefault(name, value) is not value:
                    raise ValueError(f"{name} means two things")
            stmts += body
            constants.append(tuple(consts))
            if state:
                stateful.append(k)
        total: ast.expr = ast.Name("_f0", ast.Load())
        for k in range(1, len(kinds)):  # ((f0 + f1) + f2) + ...: Scene.force's order
            total = ast.BinOp(total, ast.Add(), ast.Name(f"_f{k}", ast.Load()))
        stmts.append(ast.Return(total))
        label = "+".join(c.__name__ for c in kinds)
        parts = _template(stmts, constants, names, stateful, label)
        if parts is None:
            raise ValueError("a constant folded")
        # the class's: _oK = self.oK for an object with a state, and the constants
        # (_0_position, _0_stiffness, ...) = self._c, one load and one unpack
        head: list[ast.stmt] = [
            ast.Assign([ast.Name(f"_o{k}", ast.Store())],
                       ast.Attribute(ast.Name("self", ast.Load()), f"o{k}", ast.Load()))
            for k in stateful]
        locals_ = [ast.Name(f"_{k}_{c}", ast.Store()) for k, cs in enumerate(constants)
                   for c in cs]
        if locals_:
            head.append(ast.Assign([ast.Tuple(locals_, ast.Store())],
                                   ast.Attribute(ast.Name("self", ast.Load()), "_c",
                                                 ast.Load())))
        args = ast.arguments(posonlyargs=[], args=[ast.arg("self"), ast.arg("x"),
                                                   ast.arg("v")],
                             kwonlyargs=[], kw_defaults=[], defaults=[])
        func = ast.FunctionDef("force", args, head + copy.deepcopy(stmts), [], None)
        module = ast.fix_missing_locations(ast.Module([func], []))
        code = compile(module, f"<scene {label}>", "exec")
    except (OSError, TypeError, ValueError, SyntaxError):
        return None
    namespace: dict[str, Any] = dict(names)
    exec(code, namespace)
    force = namespace["force"]
    force.__qualname__ = f"{scene_cls.__name__}Inlined.force"
    force.__module__ = scene_cls.__module__
    force.__doc__ = f"The forces of {label}, inlined (scene_inline)."
    cls = type(f"{scene_cls.__name__}Inlined", (scene_cls,),
               {"force": force, "__module__": scene_cls.__module__, "kinds": label})
    return cls, parts, tuple(constants)
