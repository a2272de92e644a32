"""The numba side of :mod:`hapticd.sweep.jit`: a method call on one of the run's records
is its class's own method, compiled as written and inlined where it is called; a float
tuple attribute reads its fields as a tuple; plain functions are compiled with the plain
functions they call. (The records themselves, and which class each stands for, are
:mod:`hapticd.sweep.jit`'s.)
"""

from __future__ import annotations

import types as pytypes
from typing import Any

__all__ = ["OffFastPath", "jit_function", "install", "CLASSES", "TUPLE"]


class OffFastPath(Exception):
    """A compiled run reached a method only the Python object can run (a fault)."""


CLASSES: dict[Any, type] = {}  # numba Record type -> the Python class it stands for
TUPLE = "__item"  # name__item0, name__item1, ...: the fields holding a tuple attribute
_JITTED: dict[Any, Any] = {}  # plain function -> its numba dispatcher

def jit_function(fn: Any, cache: bool = False, entry: bool = False) -> Any:
    """``fn`` compiled by numba, with the plain functions it calls compiled too (the same
    code object, its globals pointing at their compiled forms). ``entry``: called from
    Python (the loop); the rest are called from compiled code only."""
    done = _JITTED.get(fn)
    if done is not None:
        return done
    from numba import njit

    # only an entry is called from Python: the rest need no wrappers (~10 % less compile)
    options = {} if entry else {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}
    done = _JITTED[fn] = njit(_clone(fn, fn.__name__), cache=cache, inline="always",
                              **options)
    return done


def _clone(fn: Any, name: str) -> Any:
    """``fn``'s code with its globals' plain functions compiled (:func:`jit_function`)."""
    g = dict(fn.__globals__)
    for global_name in fn.__code__.co_names:
        value = g.get(global_name)
        if isinstance(value, pytypes.FunctionType):
            g[global_name] = jit_function(value)
    clone = pytypes.FunctionType(fn.__code__, g, name, fn.__defaults__, fn.__closure__)
    clone.__qualname__ = name
    return clone


# -- records' methods and tuples, as numba sees them ----------------------------------
#
# ``rec.name(...)`` on one of our records is the method ``name`` of the record's class
# itself, inlined into the caller as numba types it (its body, its own method calls
# inlined in turn), so that the tick loop is one function as a C loop would be (measured:
# 26–30 ns a tick, against ~37 ns calling each method); where numba cannot compile the
# method, a stub that raises OffFastPath. numba types an attribute of a record with its
# record template (the fields), which raises for a name it does not know, and which
# comes before any template installed after numba typed its first function; so that
# template itself is taught, once, to answer every method and tuple of our records
# (install), from a template per (record type, name) made as it meets them.

_INSTALLED = False
_METHODS: dict[tuple, Any] = {}  # (record type, name) -> its method template class
_BY_TYPE: dict[str, dict[Any, Any]] = {}  # name -> record type -> its method template
_LOWERED: set[str] = set()


def install() -> None:
    """Make numba's record attributes answer our records' methods and tuples (once)."""
    global _INSTALLED
    if _INSTALLED:
        return
    _INSTALLED = True
    from numba.core.typing.arraydecl import RecordAttribute

    fields = RecordAttribute.generic_resolve

    def generic_resolve(self, typ, attr):
        if typ in CLASSES and attr not in typ.fields:
            if f"{attr}{TUPLE}0" in typ.fields:
                return _tuple_type(typ, attr)
            template = _method_template(self.context, typ, attr)
            if template is not None:
                return template._resolve(typ, attr)
        return fields(self, typ, attr)

    RecordAttribute.generic_resolve = generic_resolve


def _method_template(context: Any, rtype: Any, name: str) -> Any:
    """The template of ``rec.name(...)`` for records of ``rtype`` (one per context), or
    None if the record's class has no such method."""
    key = (rtype, name, context)
    template = _METHODS.get(key)
    if template is None:
        fn = getattr(CLASSES[rtype], name, None)
        typer = _typer(rtype, name, fn) if isinstance(fn, pytypes.FunctionType) else None
        if typer is None:
            return None
        template = _METHODS[key] = _method_class(rtype, name, typer)(context)
        # registered while numba types a caller: its contexts load them now
        from numba.core.registry import cpu_target

        context.refresh()
        cpu_target.target_context.refresh()
    return template


def _typer(rtype: Any, name: str, fn: Any) -> Any:
    """A typer with ``fn``'s own parameters (numba checks that the implementation's
    match) choosing ``fn``'s clone, or a stub with them that raises OffFastPath."""
    import inspect

    params = list(inspect.signature(fn).parameters.values())
    if not params or any(p.kind not in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                         for p in params):
        return None  # *args, **kwargs: not a method numba calls
    defaults = {p.name: p.default for p in params if p.default is not p.empty}
    sig = ", ".join(p.name + (f"=_d[{p.name!r}]" if p.name in defaults else "")
                    for p in params)
    args = ", ".join(p.name for p in params)
    ns: dict[str, Any] = {"_d": defaults, "_pick": _pick, "OffFastPath": OffFastPath}
    exec(f"def typer({sig}):\n    return _pick(typer, ({args},))\n"
         f"def stub({sig}):\n    raise OffFastPath()\n", ns)
    symbol = _symbol(rtype, name, len(params))  # unique names: see _symbol
    typer, stub = ns["typer"], ns["stub"]
    for f in (typer, stub):
        f.__name__ = f.__qualname__ = f"{f.__name__}_{symbol}"
        f.__module__ = __name__
    typer.fn, typer.stub, typer.clone = fn, stub, None
    typer.symbol = symbol
    return typer


def _pick(typer: Any, argtypes: tuple) -> Any:
    """The implementation for these argument types: the method's clone if numba
    compiles it, else its stub."""
    from numba import types

    given = tuple(a for a in argtypes if a is not None
                  and not isinstance(a, (types.Omitted, types.NoneType)))
    try:
        jit_function(typer.fn).compile(given)
    except Exception:  # numba's typing or bytecode errors: off the fast path
        return typer.stub
    if typer.clone is None:
        typer.clone = _clone(typer.fn, f"inline_{typer.symbol}")
        typer.clone.__module__ = __name__
    return typer.clone


def _method_class(rtype: Any, name: str, typer: Any) -> type:
    """numba's overload_method template of ``typer``, inlined, with its lowering by
    record type (numba lowers a method call by (type class, name): one implementation
    for all records, which here calls the template of the call's own record type)."""
    from numba import types
    from numba.core.typing.templates import make_overload_method_template
    from numba.extending import overload

    overload(typer, inline="always")(typer)
    base = make_overload_method_template(types.Record, name, typer, inline="always",
                                         prefer_literal=False)

    class Method(base):
        def _init_once(self):
            _BY_TYPE.setdefault(name, {})[rtype] = self
            if name in _LOWERED:
                return
            _LOWERED.add(name)
            registry = self._get_target_registry("method")

            @registry.lower((types.Record, name), types.Record, types.VarArg(types.Any))
            def method_impl(context, builder, sig, args):
                own = _BY_TYPE[name][sig.args[0]]
                typing = context.typing_context
                fnty = own._get_function_type(typing, sig.args[0])
                call = context.get_function(
                    fnty, own._get_signature(typing, fnty, sig.args, {}))
                context.add_linking_libs(getattr(call, "libs", ()))
                return call(builder, args)

    return Method


def _tuple_type(rtype: Any, name: str) -> Any:
    """``rec.name`` of a float tuple held as fields ``name__item0`` …: a UniTuple, read by
    the lowering of :func:`_lower_tuple`."""
    from numba import types

    n = sum(1 for f in rtype.fields if f.startswith(f"{name}{TUPLE}"))
    _lower_tuple(name)
    return types.UniTuple(types.float64, n)


_TUPLES_LOWERED: set[str] = set()


def _lower_tuple(name: str) -> None:
    if name in _TUPLES_LOWERED:
        return
    _TUPLES_LOWERED.add(name)
    from numba import types
    from numba.core.imputils import lower_getattr

    @lower_getattr(types.Record, name)
    def get(context, builder, typ, value):
        n = sum(1 for f in typ.fields if f.startswith(f"{name}{TUPLE}"))
        items = [context.get_getattr(typ, f"{name}{TUPLE}{i}")(
            context, builder, typ, value, f"{name}{TUPLE}{i}") for i in range(n)]
        return context.make_tuple(builder, types.UniTuple(types.float64, n), items)

    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()  # registered while numba types a caller


def _symbol(rec: Any, name: str, n: int) -> str:
    """A name for a generated implementation, unique to its record type and method.
    numba names compiled code by module, name and a counter that restarts in every
    process; code loaded from its disk cache keeps the names it was saved with, so two
    generated functions both called ``impl`` could meet under one name and one of them
    run in place of the other."""
    import hashlib

    digest = hashlib.sha1(f"{rec}|{name}|{n}".encode()).hexdigest()[:16]
    return f"{CLASSES[rec].__name__}_{name.strip('_')}_{n}_{digest}"
