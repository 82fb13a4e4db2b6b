"""The static checks of generated reward code refuse every forbidden name and attribute in every
spelling that reaches it (study/world/rewards/checks.py).

The lists below are written out here, not read from the module: they are what the checks must
refuse, so an entry dropped from the module's lists fails a test (a name read from the module
would leave with it). The module's own lists are run through the same spellings as well, so that
an entry added there is refused in every spelling too.
"""

from __future__ import annotations

import re

import pytest

from study.world.rewards import checks
from study.world.rewards.checks import CheckError, check_source

# The builtins and modules that reach outside the expression language.
NAMES = (
    "open", "exec", "eval", "compile", "getattr", "setattr", "delattr", "hasattr", "globals",
    "locals", "vars", "dir", "input", "breakpoint", "help", "memoryview", "type", "object",
    "super", "classmethod", "staticmethod", "property", "exit", "quit", "copyright", "credits",
    "license", "bytearray",
    "os", "sys", "subprocess", "socket", "shutil", "pathlib", "io", "builtins", "importlib",
    "ctypes", "signal", "resource", "threading", "multiprocessing", "pickle", "marshal",
)
# numpy's (and Python objects') ways out: files, pickles, foreign code, frames, os/sys.
ATTRIBUTES = (
    "load", "loads", "save", "savez", "savez_compressed", "savetxt", "loadtxt", "genfromtxt",
    "fromfile", "tofile", "dump", "dumps", "memmap", "fromregex", "DataSource", "ctypeslib",
    "ctypes", "lib", "f2py", "distutils", "testing", "show_config", "show_runtime", "info",
    "lookfor", "source", "who", "os", "sys", "recfromtxt", "recfromcsv", "open", "system",
    "environ", "getenv", "popen", "exec", "eval", "compile", "import_module", "from_dlpack",
    "frame", "f_globals", "f_back", "f_locals", "gi_frame", "gi_code", "cr_frame", "tb_frame",
    "mro", "format_map",
)

BODY = "def reward(state):\n    return state['energy_j']\n"


def refused(source: str, reason: str) -> None:
    refused_like(source, re.escape(reason))


def refused_like(source: str, pattern: str) -> None:
    with pytest.raises(CheckError, match=pattern):
        check_source(source)


# ------------------------------------------------------------------ a few cases by hand


def test_from_numpy_import_ctypeslib_is_refused_at_the_import():
    refused("from numpy import ctypeslib\n" + BODY, "import of the attribute 'ctypeslib'")
    refused("from numpy import ctypeslib as c\n" + BODY, "import of the attribute 'ctypeslib'")
    refused("from numpy import where, ctypeslib\n" + BODY, "'ctypeslib'")
    refused("import numpy.ctypeslib\n" + BODY, "import of 'numpy.ctypeslib'")
    refused("import numpy.ctypeslib as c\n" + BODY, "import of 'numpy.ctypeslib'")
    refused("import numpy as np\ndef reward(state):\n    np.ctypeslib.load_library\n    return 0\n",
            "use of the attribute 'ctypeslib'")


def test_a_star_import_is_refused_as_it_would_bring_numpys_load_in_as_a_plain_name():
    refused("from numpy import *\ndef reward(state):\n    return load('x')\n",
            "'from numpy import *'")
    refused("from math import *\n" + BODY, "'from math import *'")


def test_the_attribute_and_the_import_spellings_of_numpys_file_functions():
    refused("import numpy as np\ndef reward(state):\n    return np.fromfile('x')\n",
            "use of the attribute 'fromfile'")
    refused("from numpy import save as keep\n" + BODY, "import of the attribute 'save'")
    refused("import numpy\ndef reward(state):\n    return numpy.lib.format\n",
            "use of the attribute 'lib'")
    refused("import numpy as np\ndef reward(state):\n    return np.linalg.os\n",
            "use of the attribute 'os'")


def test_a_forbidden_name_as_an_alias_a_parameter_a_definition_or_an_attribute():
    refused("import numpy as open\n" + BODY, "alias 'open' is not allowed")
    refused("from math import pi as eval\n" + BODY, "alias 'eval' is not allowed")
    refused("def reward(globals):\n    return 0\n", "parameter 'globals' is not allowed")
    refused("def vars(x):\n    return x\n" + BODY, "definition of 'vars' is not allowed")
    refused("class type:\n    pass\n" + BODY, "definition of 'type' is not allowed")
    refused("import numpy as np\ndef reward(state):\n    return np.type\n",
            "use of the attribute 'type'")
    refused("from numpy import getattr\n" + BODY, "import of 'getattr' is not allowed")


def test_plain_reward_code_still_passes():
    source = ("import math\nimport numpy as np\nfrom numpy import where, exp as e\n"
              "from math import pi as tau\n\n"
              "def reward(state):\n"
              "    energy = state['energy_j'].sum(axis=-1, keepdims=True)\n"
              "    near = np.minimum(state['pair_distance'], 10.0).mean(axis=-1)\n"
              "    return where(near > 1.0, -energy / 100.0, e(-near)) + 0.0 * math.cos(tau)\n")
    tree = check_source(source)
    assert [type(n).__name__ for n in tree.body] == [
        "Import", "Import", "ImportFrom", "ImportFrom", "FunctionDef"]


# ------------------------------------------------------------------ every name, every spelling

# Each spelling: the source, and a pattern of the reason (a name that is also a forbidden
# attribute, such as open or os, may be refused as either when imported).
NAME_SPELLINGS = {
    "use": ("def reward(state):\n    return {x}\n", "use of '{x}' is not allowed"),
    "call": ("def reward(state):\n    return {x}(state)\n", "use of '{x}' is not allowed"),
    "assignment": ("def reward(state):\n    {x} = 1\n    return state\n",
                   "use of '{x}' is not allowed"),
    "from numpy import": ("from numpy import {x}\n" + BODY,
                          "import of ('{x}' is not allowed|the attribute '{x}')"),
    "from math import ... as": ("from math import {x} as y\n" + BODY,
                                "import of ('{x}' is not allowed|the attribute '{x}')"),
    "import numpy as": ("import numpy as {x}\n" + BODY, "alias '{x}' is not allowed"),
    "from math import pi as": ("from math import pi as {x}\n" + BODY,
                               "alias '{x}' is not allowed"),
    "parameter": ("def reward({x}):\n    return 0\n", "parameter '{x}' is not allowed"),
    "definition": ("def {x}(y):\n    return y\n" + BODY, "definition of '{x}' is not allowed"),
    "attribute": ("import numpy as np\ndef reward(state):\n    return np.{x}\n",
                  "use of the attribute '{x}'"),
    "import": ("import {x}\n" + BODY, r"import of '{x}' \(only math and numpy"),
}

ATTRIBUTE_SPELLINGS = {
    "attribute of numpy": ("import numpy as np\ndef reward(state):\n    return np.{x}\n",
                           "use of the attribute '{x}'"),
    "attribute of math": ("import math\ndef reward(state):\n    return math.{x}\n",
                          "use of the attribute '{x}'"),
    "attribute of anything": ("def reward(state):\n    return state.{x}\n",
                              "use of the attribute '{x}'"),
    "attribute of a submodule": ("import numpy\ndef reward(state):\n    return numpy.linalg.{x}\n",
                                 "use of the attribute '{x}'"),
    "from numpy import": ("from numpy import {x}\n" + BODY, "import of the attribute '{x}'"),
    "from numpy import ... as": ("from numpy import {x} as y\n" + BODY,
                                 "import of the attribute '{x}'"),
    "from math import": ("from math import {x}\n" + BODY, "import of the attribute '{x}'"),
    "import numpy.": ("import numpy.{x}\n" + BODY, "import of 'numpy.{x}'"),
    "import numpy. ... as": ("import numpy.{x} as y\n" + BODY, "import of 'numpy.{x}'"),
}


def not_refused(source: str, pattern: str, words) -> list[str]:
    """The words of ``words`` whose spelling in ``source`` passes, or fails for another
    reason than ``pattern`` says."""
    missed = []
    for word in words:
        try:
            check_source(source.format(x=word))
        except CheckError as err:
            if not re.search(pattern.format(x=word), str(err)):
                missed.append(f"{word}: {err}")
        else:
            missed.append(f"{word}: passed")
    return missed


@pytest.mark.parametrize("spelling", sorted(NAME_SPELLINGS))
def test_every_forbidden_name_is_refused_in_every_spelling(spelling):
    source, pattern = NAME_SPELLINGS[spelling]
    assert not_refused(source, pattern, NAMES) == []


@pytest.mark.parametrize("spelling", sorted(ATTRIBUTE_SPELLINGS))
def test_every_forbidden_attribute_is_refused_in_every_spelling(spelling):
    source, reason = ATTRIBUTE_SPELLINGS[spelling]
    assert not_refused(source, re.escape(reason).replace(r"\{x\}", "{x}"), ATTRIBUTES) == []


def test_the_modules_lists_hold_at_least_these_and_each_of_theirs_is_refused_too():
    assert set(NAMES) <= checks.FORBIDDEN_NAMES
    assert set(ATTRIBUTES) <= checks.FORBIDDEN_ATTRIBUTES
    for source, pattern in NAME_SPELLINGS.values():
        assert not_refused(source, pattern, sorted(checks.FORBIDDEN_NAMES)) == []
    for source, reason in ATTRIBUTE_SPELLINGS.values():
        assert not_refused(source, re.escape(reason).replace(r"\{x\}", "{x}"),
                           sorted(checks.FORBIDDEN_ATTRIBUTES)) == []


# ------------------------------------------------------------------ the other checks


def test_names_and_attributes_that_begin_with_an_underscore():
    refused("def reward(state):\n    return state._data\n",
            "access to the attribute '_data' (no underscore or dunder attributes)")
    refused("def reward(state):\n    _x = 1\n    return _x\n",
            "use of '_x' (no names beginning with '_')")
    refused("from numpy import _core\n" + BODY, "import of '_core' (no names beginning with '_')")
    refused("import numpy as _np\n" + BODY, "alias '_np' (no names beginning with '_')")
    refused("def reward(_state):\n    return 0\n", "parameter '_state'")
    refused("def _helper(x):\n    return x\n" + BODY, "definition of '_helper'")


def test_imports_other_than_math_and_numpy_and_relative_imports():
    refused("import os\n" + BODY, "line 1: import of 'os' (only math and numpy may be imported)")
    refused("import math, json\n" + BODY, "import of 'json'")
    refused("from os import path\n" + BODY,
            "line 1: import from 'os' (only math and numpy may be imported)")
    refused("from . import numpy\n" + BODY, "import from None")
    refused("from .numpy import where\n" + BODY, "import from 'numpy'")


@pytest.mark.parametrize(("source", "kind"), [
    ("async def reward(state):\n    return 0\n", "AsyncFunctionDef"),
    ("def reward(state):\n    global x\n    return 0\n", "Global"),
    ("def reward(state):\n    def inner():\n        nonlocal state\n    return 0\n",
     "Nonlocal"),
])
def test_async_code_and_global_or_nonlocal_declarations(source, kind):
    refused(source, f"{kind} is not allowed")


def test_a_string_with_a_double_underscore_but_not_one_without():
    refused("def reward(state):\n    return state['__class__']\n",
            "line 2: a string containing '__'")
    check_source("def reward(state):\n    return state['energy_j'] * len('a_b')\n")


def test_the_length_limit_is_inclusive():
    padding = "#" * (checks.MAX_SOURCE_CHARS - len(BODY) - 1) + "\n"
    assert len(padding + BODY) == 20_000
    check_source(padding + BODY)
    refused("#" + padding + BODY, "source is 20001 characters, more than 20000")


def test_a_syntax_error_says_its_line():
    refused("import numpy\n\ndef reward(state)\n    return 0\n", "syntax error at line 3")


def test_reward_must_be_a_top_level_function_of_exactly_one_parameter():
    refused("def rewards(state):\n    return 0\n",
            "no top-level function 'def reward(state)'")
    refused("class A:\n    def reward(self):\n        return 0\n",
            "no top-level function 'def reward(state)'")
    for signature in ("", "a, b", "*args", "state, *args", "state, **kw", "state, *, k",
                      "a, /, b"):
        refused(f"def reward({signature}):\n    return 0\n",
                "reward must take exactly one parameter: reward(state)")
    check_source("def reward(state, /):\n    return 0\n")  # one positional-only: fine
    # The last definition of reward is the one that counts.
    check_source("def reward(a, b):\n    return 0\n" + BODY)
    refused(BODY + "def reward(a, b):\n    return 0\n", "exactly one parameter")


def test_every_problem_is_reported_in_line_order_each_once_and_at_most_five():
    source = ("import os\n"                      # line 1
              "def reward(state):\n"
              "    open(state)\n"                # line 3
              "    open(state)\n"                # line 4: another line, another problem
              "    return eval(state)\n")        # line 5
    with pytest.raises(CheckError) as caught:
        check_source(source)
    assert str(caught.value) == (
        "line 1: import of 'os' (only math and numpy may be imported); "
        "line 3: use of 'open' is not allowed; line 4: use of 'open' is not allowed; "
        "line 5: use of 'eval' is not allowed")
    many = "def reward(state):\n" + "".join(f"    x = {name}\n" for name in NAMES[:7])
    with pytest.raises(CheckError) as caught:
        check_source(many)
    parts = str(caught.value).split("; ")
    assert parts[:5] == [f"line {2 + i}: use of '{name}' is not allowed"
                         for i, name in enumerate(NAMES[:5])]
    assert parts[5:] == ["..."]
    exactly_five = "def reward(state):\n" + "".join(f"    x = {n}\n" for n in NAMES[:5])
    with pytest.raises(CheckError) as caught:
        check_source(exactly_five)
    assert not str(caught.value).endswith("...")
    assert len(str(caught.value).split("; ")) == 5
