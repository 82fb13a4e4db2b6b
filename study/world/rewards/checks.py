"""Static checks of generated reward code, before anything of it runs.

A candidate passes when it parses, is at most ``MAX_SOURCE_CHARS`` long, imports only ``math``
and ``numpy``, never touches an attribute or name that begins with an underscore (dunders such
as ``().__class__.__mro__`` and numpy's private modules), names none of the builtins that reach
outside the expression language (``open``, ``exec``, ``eval``, ``compile``, ``getattr``,
``globals``, ``__import__``, ...) and none of numpy's file, process or foreign-code entry points
(``load``, ``save``, ``fromfile``, ``tofile``, ``memmap``, ``ctypeslib``, ``lib``, ...), and
defines ``reward`` with exactly one parameter at top level.

Each forbidden name and attribute is refused in every spelling that reaches it: a forbidden name
used, defined, taken as a parameter, bound by ``as``, imported (``from numpy import open``) or
read as an attribute (``np.os``); a forbidden attribute read (``np.ctypeslib``) or imported
(``from numpy import ctypeslib``, also ``... as c``). ``from ... import *`` is refused: it would
bring numpy's ``load``, ``save``, ... in as plain names.

These checks are the first of several layers (docs/reward_design.md): code that passes still
runs only in the sandbox.
"""

from __future__ import annotations

import ast

MAX_SOURCE_CHARS = 20_000
ALLOWED_IMPORTS = frozenset({"math", "numpy"})
FORBIDDEN_NAMES = frozenset({
    "open", "exec", "eval", "compile", "getattr", "setattr", "delattr", "hasattr", "globals",
    "locals", "vars", "dir", "input", "breakpoint", "help", "memoryview", "type", "object",
    "super", "classmethod", "staticmethod", "property", "exit", "quit", "copyright", "credits",
    "license", "bytearray",
    "os", "sys", "subprocess", "socket", "shutil", "pathlib", "io", "builtins", "importlib",
    "ctypes", "signal", "resource", "threading", "multiprocessing", "pickle", "marshal",
})
# numpy's ways out of the array language: files, pickles, foreign code, its own submodules
# of utilities (each of which re-exports os/sys somewhere).
FORBIDDEN_ATTRIBUTES = frozenset({
    "load", "loads", "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt",
    "fromfile", "tofile", "dump", "dumps", "memmap", "fromregex", "DataSource", "ctypeslib",
    "ctypes", "lib", "f2py", "distutils", "testing", "show_config", "show_runtime", "info",
    "lookfor", "source", "who", "os", "sys", "recfromtxt", "recfromcsv", "open", "system",
    "environ", "getenv", "popen", "exec", "eval", "compile", "import_module", "from_dlpack",
    "frame", "f_globals", "f_back", "f_locals", "gi_frame", "gi_code", "cr_frame", "tb_frame",
    "mro", "format_map",
})


class CheckError(ValueError):
    """The candidate failed a static check; the message says which and where."""


def check_source(source: str) -> ast.Module:
    """The parsed module of a candidate that passes every check; else ``CheckError``."""
    if len(source) > MAX_SOURCE_CHARS:
        raise CheckError(f"source is {len(source)} characters, more than {MAX_SOURCE_CHARS}")
    try:
        tree = ast.parse(source, mode="exec")
    except SyntaxError as err:
        raise CheckError(f"syntax error at line {err.lineno}: {err.msg}") from None
    problems = []
    for node in ast.walk(tree):
        try:
            _check_node(node)
        except CheckError as err:
            problems.append((getattr(node, "lineno", 0), str(err)))
    if problems:  # all of them, in line order: the log shows the whole story
        unique = list(dict.fromkeys(text for _, text in sorted(problems, key=lambda p: p[0])))
        raise CheckError("; ".join(unique[:5]) + ("; ..." if len(unique) > 5 else ""))
    rewards = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "reward"]
    if not rewards:
        raise CheckError("no top-level function 'def reward(state)'")
    args = rewards[-1].args
    if (len(args.posonlyargs) + len(args.args) != 1 or args.vararg or args.kwarg
            or args.kwonlyargs):
        raise CheckError("reward must take exactly one parameter: reward(state)")
    return tree


def _where(node: ast.AST) -> str:
    return f"line {getattr(node, 'lineno', '?')}"


def _check_node(node: ast.AST) -> None:
    if isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name not in ALLOWED_IMPORTS:
                raise CheckError(f"{_where(node)}: import of {alias.name!r} (only math and "
                                 "numpy may be imported)")
    elif isinstance(node, ast.ImportFrom):
        if node.level or node.module not in ALLOWED_IMPORTS:
            raise CheckError(f"{_where(node)}: import from {node.module!r} (only math and "
                             "numpy may be imported)")
        for alias in node.names:
            if alias.name == "*":
                raise CheckError(f"{_where(node)}: 'from {node.module} import *' (import the "
                                 "names you use)")
            # `from numpy import ctypeslib` reads numpy's attribute: the attributes' list holds.
            if alias.name in FORBIDDEN_ATTRIBUTES:
                raise CheckError(f"{_where(node)}: import of the attribute {alias.name!r}")
            _check_identifier(alias.name, node, "import of")
    elif isinstance(node, ast.Attribute):
        if node.attr.startswith("_"):
            raise CheckError(f"{_where(node)}: access to the attribute {node.attr!r} "
                             "(no underscore or dunder attributes)")
        if node.attr in FORBIDDEN_ATTRIBUTES or node.attr in FORBIDDEN_NAMES:
            raise CheckError(f"{_where(node)}: use of the attribute {node.attr!r}")
    elif isinstance(node, ast.Name):
        _check_identifier(node.id, node, "use of")
    elif isinstance(node, ast.FunctionDef | ast.ClassDef):
        _check_identifier(node.name, node, "definition of")
    elif isinstance(node, ast.arg):
        _check_identifier(node.arg, node, "parameter")
    elif isinstance(node, ast.alias) and node.asname:
        _check_identifier(node.asname, node, "alias")
    elif isinstance(node, ast.AsyncFunctionDef | ast.Await | ast.AsyncFor | ast.AsyncWith
                    | ast.Global | ast.Nonlocal):
        raise CheckError(f"{_where(node)}: {type(node).__name__} is not allowed")
    elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "__" in node.value:
        # Strings are inert without getattr/eval, but a dunder inside one is never needed.
        raise CheckError(f"{_where(node)}: a string containing '__'")


def _check_identifier(name: str, node: ast.AST, what: str) -> None:
    if name.startswith("_"):
        raise CheckError(f"{_where(node)}: {what} {name!r} (no names beginning with '_')")
    if name in FORBIDDEN_NAMES:
        raise CheckError(f"{_where(node)}: {what} {name!r} is not allowed")
