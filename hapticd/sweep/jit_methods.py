"""The numba side of :mod:`hapticd.sweep.jit`: a method call on one of the run's records
is its class's own method, compiled as written; a float tuple attribute reads its fields
as a tuple; plain functions are compiled with the plain functions they call. (The
records themselves, and which class each stands for, are :mod:`hapticd.sweep.jit`'s.)

Each method and plain function is compiled once per argument types, as a function of
its own that LLVM inlines wherever it is called (``forceinline``: LLVM's
``alwaysinline``), so that the tick loop is one function as a C loop would be. numba's
own inlining (``inline="always"``) gives the same machine code but types each callee
again at every call site, its callees in turn: 15–30 s of compile per kind of point
against 2–4 s this way (benchmarks/bench_zwidth.py prints the first map's compile).

Only numba's extension API is used: an attribute template (``infer_getattr``) keyed on
each of our record types, so that numba asks it, not the generic record template, for
that type's attributes; a method is a bound function whose typing compiles the method
and whose lowering (``lower_builtin``) calls what was compiled.
"""

from __future__ import annotations

import inspect
import types as pytypes
from typing import Any

__all__ = ["OffFastPath", "jit_function", "register", "CLASSES", "TUPLE"]


class OffFastPath(Exception):
    """A compiled run reached a method only the Python object can run (a fault)."""


CLASSES: dict[Any, type] = {}  # numba Record type -> the Python class it stands for
TUPLE = "__item"  # name__item0, name__item1, ...: the fields holding a tuple attribute
_JITTED: dict[Any, Any] = {}  # plain function -> its numba dispatcher
# LLVM inlines every callee (its 'alwaysinline'); only an entry is called from Python,
# the rest need no wrappers (~10 % less compile)
_CALLEE = {"forceinline": True, "no_cpython_wrapper": True, "no_cfunc_wrapper": True}


def jit_function(fn: Any, cache: bool = False, entry: bool = False) -> Any:
    """``fn`` compiled by numba, with the plain functions it calls compiled too (the same
    code object, its globals pointing at their compiled forms). ``entry``: called from
    Python (the loop); the rest are called from compiled code only."""
    done = _JITTED.get(fn)
    if done is not None:
        return done
    from numba import njit

    options = {} if entry else _CALLEE
    done = _JITTED[fn] = njit(_clone(fn, fn.__name__), cache=cache, **options)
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

_CHOSEN: dict[tuple, Any] = {}  # (record type, name, argument types) -> its dispatcher
_STUBS: dict[tuple, Any] = {}  # (record type, name) -> the stub's dispatcher


def register(rtype: Any, cls: type) -> None:
    """Make numba answer the attributes of records of ``rtype`` (numba's Record type of
    one of our dtypes) as ``cls``'s: its fields, its float tuples, its methods."""
    if rtype in CLASSES:
        if CLASSES[rtype] is not cls:  # one record type cannot stand for two classes
            raise TypeError(f"{cls.__qualname__} and {CLASSES[rtype].__qualname__} have "
                            f"the same record layout; jit.struct_dtype marks each class")
        return
    from numba import types
    from numba.core.typing.templates import AttributeTemplate, infer_getattr
    from numba.extending import lower_builtin

    CLASSES[rtype] = cls
    methods = {}
    for name in dir(cls):
        fn = getattr(cls, name, None)
        if not name.startswith("__") and isinstance(fn, pytypes.FunctionType):
            methods[name] = _method_template(rtype, name, fn)
            lower_builtin((rtype, name), rtype, types.VarArg(types.Any))(_caller(name))
    tuples = {f.split(TUPLE)[0] for f in rtype.fields if TUPLE in f}
    for name in tuples:
        _lower_tuple(name)

    class Attributes(AttributeTemplate):
        key = rtype  # numba asks the templates of the type itself, not of types.Record

        def generic_resolve(self, typ, attr):
            if attr in typ.fields:
                return typ.typeof(attr)
            if attr in tuples:
                return _tuple_type(typ, attr)
            if attr in methods:
                return types.BoundFunction(methods[attr], typ)
            return None

    infer_getattr(Attributes)  # (numba loads new templates when it next compiles)


def _method_template(rtype: Any, name: str, fn: Any) -> type:
    """The typing of ``rec.name(...)``: ``fn`` compiled for these arguments, or, if numba
    cannot compile it, a stub with its parameters that raises OffFastPath."""
    from numba.core.typing.templates import AbstractTemplate

    own: list = []  # its dispatcher, made when first called: this record type's alone

    def generic(self, args, kws):
        from numba import njit, types

        if not own:  # not jit_function(fn): a class's subclass shares fn, and numba
            # would weigh the subclass's record as a subtype of the class's
            own.append(njit(_clone(fn, fn.__name__), **_CALLEE))
        args = (rtype, *args)
        for disp in (own[0], _stub(rtype, name, fn)):
            try:
                sig = self.context.resolve_function_type(types.Dispatcher(disp), args,
                                                         kws)
            except Exception:  # numba's typing or bytecode errors: off the fast path
                continue
            if sig is not None:
                _CHOSEN[(rtype, name, sig.args)] = disp
                return sig.as_method()
        return None

    return type(f"Method_{_symbol(rtype, name)}", (AbstractTemplate,),
                {"key": (rtype, name), "generic": generic})


def _caller(name: str) -> Any:
    """The lowering of ``rec.name(...)``: a call of what its typing chose (compiled)."""

    def call_chosen(context, builder, sig, args):
        from numba import types

        disp = _CHOSEN[(sig.args[0], name, sig.args)]
        call = context.get_function(types.Dispatcher(disp), sig)
        context.add_linking_libs(getattr(call, "libs", ()))
        return call(builder, args)

    return call_chosen


def _stub(rtype: Any, name: str, fn: Any) -> Any:
    """A function with ``fn``'s parameters that raises OffFastPath, compiled."""
    key = (rtype, name)
    stub = _STUBS.get(key)
    if stub is None:
        params = list(inspect.signature(fn).parameters.values())
        defaults = {p.name: p.default for p in params if p.default is not p.empty}
        sig = ", ".join(p.name + (f"=_d[{p.name!r}]" if p.name in defaults else "")
                        for p in params)
        ns: dict[str, Any] = {"_d": defaults, "OffFastPath": OffFastPath}
        exec(f"def stub({sig}):\n    raise OffFastPath()\n", ns)
        f = ns["stub"]
        # a name unique to the record type and method: see _symbol
        f.__name__ = f.__qualname__ = f"stub_{_symbol(rtype, name)}"
        f.__module__ = __name__
        stub = _STUBS[key] = jit_function(f)
    return stub


def _tuple_type(rtype: Any, name: str) -> Any:
    """``rec.name`` of a float tuple held as fields ``name__item0`` …: a UniTuple, read by
    the lowering of :func:`_lower_tuple`."""
    from numba import types

    n = sum(1 for f in rtype.fields if f.startswith(f"{name}{TUPLE}"))
    return types.UniTuple(types.float64, n)


_TUPLES_LOWERED: set[str] = set()


def _lower_tuple(name: str) -> None:
    if name in _TUPLES_LOWERED:
        return
    _TUPLES_LOWERED.add(name)
    from numba import types
    from numba.extending import lower_getattr

    @lower_getattr(types.Record, name)
    def get(context, builder, typ, value):
        n = sum(1 for f in typ.fields if f.startswith(f"{name}{TUPLE}"))
        items = [context.get_getattr(typ, f"{name}{TUPLE}{i}")(
            context, builder, typ, value, f"{name}{TUPLE}{i}") for i in range(n)]
        return context.make_tuple(builder, types.UniTuple(types.float64, n), items)


def _symbol(rec: Any, name: str) -> str:
    """A name for a generated function, unique to its record type and method. numba
    names compiled code by module, name and a counter that restarts in every process;
    code loaded from its disk cache keeps the names it was saved with, so two generated
    functions of one name could meet and one of them run in place of the other."""
    import hashlib

    digest = hashlib.sha1(f"{rec}|{name}".encode()).hexdigest()[:16]
    return f"{CLASSES[rec].__name__}_{name.strip('_')}_{digest}"
