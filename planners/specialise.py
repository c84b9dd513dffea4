"""Compiled kernels written out for the kernels they call, so that numba can cache them.

A search calls a problem's kernels (:class:`planners.base.TreeModel`) and plug-ins
(:class:`planners.base.Plugin`) chosen at run time. Numba compiles a function that takes
functions as arguments, but cannot cache it: the key of its cache holds the functions'
identities, new in every process. A function that calls module-level functions by their
global names, however, is cached like any other. So each combination of an entry point
(the search's iteration, the rollout planner's decision), a model and its plug-ins is
written out as a module of its own: the source of every template it runs, each template's
kernels bound to module-level names, in a file whose name is the hash of that text and
of the source of every package it draws on. A second process that builds the same
combination finds the same file and numba's cache of it: nothing is compiled again. A
change to any source file it draws on gives a new file, so no cache is ever stale.

A template is a plain Python function marked with :func:`template`, written as numba
compiles it, with two conventions:

- an argument named ``model`` is the problem. Its kernels (``model.generate``,
  ``model.propagate``, ``model.is_terminal``, ``model.reward``, ``model.linearise``) are
  the model's, bound by name; its other fields (``model.data``, ``model.u_low``,
  ``model.u_high``, ``model.noise_size``) are values (:class:`planners.base.ModelValues`);
- its keyword-only arguments are its parts: the kernels of the plug-ins it is given
  (``Plugin.parts``), called as functions.

Every other global name it uses is imported from the template's own module; a template
it calls is written out too. A plug-in's kernel may also be a module-level numba function
(``@numba.njit``) that calls no model kernel: it is imported as it is.
"""

from __future__ import annotations

import ast
import functools
import getpass
import hashlib
import importlib.util
import inspect
import os
import sys
import tempfile
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

from numba.core import config
from numba.core.registry import CPUDispatcher

from planners.base import MODEL_KERNELS, Plugin, TreeModel

_MARK = "__planners_template__"
_RESERVED = "_specialised_"  # the prefix of the written module's own names


def template(fn: Callable) -> Callable:
    """Mark ``fn`` as a template: a kernel written out, with its model's kernels and its
    parts bound, by :func:`specialise` (it is not compiled on its own)."""
    setattr(fn, _MARK, True)
    return fn


def is_template(obj: Any) -> bool:
    """Whether ``obj`` is a function marked with :func:`template`."""
    return inspect.isfunction(obj) and getattr(obj, _MARK, False)


def require_compiled(kind: str, fn: Any) -> None:
    """TypeError unless ``fn`` is a numba-compiled function (what a model's kernels must be)."""
    if not isinstance(fn, CPUDispatcher):
        raise TypeError(f"{kind} must be a numba-compiled function (@numba.njit), got {fn!r}")


def require_plugin(kind: str, plugin: Plugin) -> None:
    """TypeError unless ``plugin``'s kernel, and its parts' kernels, are templates or numba
    functions (a numba function takes no parts)."""
    kernel = plugin.kernel
    if is_template(kernel):
        for name, part in plugin.parts:
            require_plugin(f"{kind} part {name!r}", part)
        return
    require_compiled(kind, kernel)
    if plugin.parts:
        raise TypeError(f"{kind}: a numba function takes no parts (only a template does)")


def specialise(entry: Callable, parts: dict[str, Plugin], model: TreeModel) -> CPUDispatcher:
    """The numba function (cached) that runs the template ``entry`` with the given parts'
    kernels and ``model``'s kernels bound (the written module is made and imported once a
    process)."""
    shape = (entry, _shape(parts), tuple(getattr(model, f) for f in MODEL_KERNELS))
    known = _SPECIALISED.get(shape)
    if known is not None:
        return known
    writer = _Writer(model)
    name = writer.function(entry, parts, entry=True)
    text = writer.text(entry, name)
    digest = hashlib.sha256(text.encode())
    for module in sorted(writer.modules):
        digest.update(_source_key(module).encode())
    key = digest.hexdigest()[:24]
    module_name = f"{_RESERVED}{entry.__name__}_{key}"
    loaded = sys.modules.get(module_name)
    if loaded is None:
        path = generated_dir() / f"{module_name}.py"
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            staging = path.with_suffix(f".{os.getpid()}.tmp")
            staging.write_text(text)
            os.replace(staging, path)
        spec = importlib.util.spec_from_file_location(module_name, path)
        loaded = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = loaded
        spec.loader.exec_module(loaded)
    _SPECIALISED[shape] = getattr(loaded, name)
    return _SPECIALISED[shape]


_SPECIALISED: dict[tuple, CPUDispatcher] = {}  # what this process has specialised


def _shape(parts: dict[str, Plugin]) -> tuple:
    """The kernels of ``parts``, nested as they are bound (what a specialisation depends
    on, beside the entry and the model's kernels)."""
    return tuple(
        (slot, plugin.kernel, _shape(dict(plugin.parts))) for slot, plugin in sorted(parts.items())
    )


def generated_dir() -> Path:
    """Where the written modules go: beside numba's cache when a cache directory is set
    (``NUMBA_CACHE_DIR``), else in the temporary directory, one folder per user."""
    if config.CACHE_DIR:
        return Path(config.CACHE_DIR) / "specialised"
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "user"
    return Path(tempfile.gettempdir()) / f"planners-specialised-{user}"


@functools.cache
def _source_key(module_name: str) -> str:
    """A hash of the source of ``module_name``'s top-level package (every ``.py`` file in
    it), or of the module's own file where it is not in a package."""
    top = sys.modules[module_name.partition(".")[0]]
    paths = getattr(top, "__path__", None)
    digest = hashlib.sha256()
    if paths:
        for root in paths:
            for file in sorted(Path(root).rglob("*.py")):
                digest.update(str(file.relative_to(root)).encode())
                digest.update(file.read_bytes())
    else:
        digest.update(Path(inspect.getfile(sys.modules[module_name])).read_bytes())
    return digest.hexdigest()


class _Writer:
    """The text of a written module: its imports and its functions."""

    def __init__(self, model: TreeModel) -> None:
        self.imports: dict[str, str] = {}  # alias -> import statement
        self.aliases: dict[int, str] = {}  # id(value) -> alias
        self.functions: list[str] = []
        self.written: dict[int, str] = {}  # id(template without parts) -> its name
        self.modules: set[str] = set()
        self.model = {}
        for field in MODEL_KERNELS:
            kernel = getattr(model, field)
            require_compiled(f"TreeModel.{field}", kernel)
            module, name = kernel.py_func.__module__, kernel.py_func.__name__
            if getattr(sys.modules.get(module), name, None) is not kernel:
                raise TypeError(
                    f"TreeModel.{field} must be a module-level numba function, got {kernel!r}"
                )
            self.model[field] = self._alias(kernel, name, module, f"model_{field}")

    def _alias(self, value: Any, name: str, module: str, wanted: str | None = None) -> str:
        """The written module's global name for ``value``, the global ``name`` of
        ``module`` (imported once)."""
        known = self.aliases.get(id(value))
        if known is not None:
            return known
        alias = wanted or name
        n = 1
        while alias in self.imports or alias.startswith(_RESERVED):
            alias, n = f"{wanted or name}_{n}", n + 1
        if inspect.ismodule(value):
            self.imports[alias] = f"import {value.__name__} as {alias}"
            self.modules.add(value.__name__)
        else:
            self.imports[alias] = f"from {module} import {name} as {alias}"
            self.modules.add(module)
        self.aliases[id(value)] = alias
        return alias

    def plugin(self, plugin: Plugin) -> str:
        """The written module's name for a plug-in's kernel."""
        kernel = plugin.kernel
        if is_template(kernel):
            return self.function(kernel, dict(plugin.parts))
        require_plugin("plug-in", plugin)
        module, name = kernel.py_func.__module__, kernel.py_func.__name__
        if getattr(sys.modules.get(module), name, None) is not kernel:
            raise TypeError(f"a plug-in's kernel must be a module-level function, got {kernel!r}")
        return self._alias(kernel, name, module)

    def function(self, fn: Callable, parts: dict[str, Plugin], entry: bool = False) -> str:
        """Write out the template ``fn`` with ``parts`` bound; its name in the module."""
        if not parts and not entry and id(fn) in self.written:
            return self.written[id(fn)]
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
        definition = tree.body[0]
        slots = [a.arg for a in definition.args.kwonlyargs]
        if sorted(slots) != sorted(parts):
            raise TypeError(
                f"template {fn.__qualname__} takes the parts {sorted(slots)}, given {sorted(parts)}"
            )
        name = f"{fn.__name__}_{len(self.functions)}"
        if not parts and not entry:
            self.written[id(fn)] = name
        self.functions.append("")  # reserve the place: parts are written first
        place = len(self.functions) - 1
        bound = {slot: self.plugin(parts[slot]) for slot in slots}
        definition.name = name
        definition.decorator_list = []
        definition.args.kwonlyargs, definition.args.kw_defaults = [], []
        _Rebinder(self, fn, bound, _local_names(definition)).visit(definition)
        decorator = "cache=True" if entry else 'inline="always"'
        source = ast.unparse(ast.fix_missing_locations(definition))
        self.functions[place] = f"@{_RESERVED}njit({decorator})\n{source}\n"
        return name

    def text(self, entry: Callable, name: str) -> str:
        """The whole module."""
        header = (
            f'"""Written by planners.specialise, not by hand: {entry.__module__}.'
            f'{entry.__qualname__} as {name}, its kernels bound by name."""\n'
            f"from numba import njit as {_RESERVED}njit\n"
        )
        imports = "\n".join(self.imports[a] for a in sorted(self.imports))
        return header + imports + "\n\n\n" + "\n\n".join(self.functions)


def _local_names(definition: ast.FunctionDef) -> set[str]:
    """The names a function binds itself: its arguments and what it assigns."""
    args = definition.args
    names = {a.arg for a in args.posonlyargs + args.args}
    names |= {a.arg for a in (args.vararg, args.kwarg) if a is not None}
    for node in ast.walk(definition):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return names


class _Rebinder(ast.NodeTransformer):
    """Renames a template's global names to the written module's: the model's kernels,
    the parts, the templates it calls, everything else imported from its module."""

    def __init__(
        self, writer: _Writer, fn: Callable, bound: dict[str, str], local: set[str]
    ) -> None:
        self.writer, self.fn, self.bound, self.local = writer, fn, bound, local

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        value = node.value
        if (
            isinstance(value, ast.Name)
            and value.id == "model"
            and "model" in self.local
            and node.attr in MODEL_KERNELS
        ):
            return ast.copy_location(ast.Name(self.writer.model[node.attr], ast.Load()), node)
        return self.generic_visit(node)

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if not isinstance(node.ctx, ast.Load):
            return node
        if node.id in self.bound:
            node.id = self.bound[node.id]
        elif node.id in self.local:
            pass
        elif node.id in self.fn.__globals__:
            value = self.fn.__globals__[node.id]
            if is_template(value):
                node.id = self.writer.function(value, {})
            else:
                node.id = self.writer._alias(value, node.id, self.fn.__module__)
        return node
