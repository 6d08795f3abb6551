"""windscope never unpickles: checked on the syntax tree of every module, not by a substring search.

A substring search misses ``import pickle as p``, ``from pickle import loads`` or ``torch.load(f, weights_only=x)``
with ``x`` false, and flags harmless text in docstrings. The walker below resolves import aliases and inspects
calls: no pickle-family module is imported, ``torch.load`` always passes ``weights_only=True`` literally,
``numpy.load`` never passes ``allow_pickle=True`` and ``pandas.read_pickle`` is never called.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "windscope"

# Modules whose loading runs arbitrary code from the file (pickle protocol underneath).
_PICKLE_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib", "shelve", "marshal"}


def _aliases(tree: ast.AST) -> dict[str, str]:
    """Local name -> dotted origin for every import in the module (``np`` -> ``numpy``, ``load`` -> ``torch.load``)."""
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                local = alias.asname or alias.name.split(".")[0]
                names[local] = alias.name if alias.asname else local
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                names[alias.asname or alias.name] = f"{node.module}.{alias.name}"
    return names


def _dotted(node: ast.expr, aliases: dict[str, str]) -> str | None:
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    parts.append(aliases.get(node.id, node.id))
    return ".".join(reversed(parts))


def _keyword_is_true(call: ast.Call, name: str) -> bool:
    return any(k.arg == name and isinstance(k.value, ast.Constant) and k.value.value is True for k in call.keywords)


def unpickling_sites(source: str, filename: str = "<source>") -> list[str]:
    """Every place in ``source`` that imports a pickle-family module or loads data in a way that may unpickle."""
    tree = ast.parse(source, filename)
    aliases = _aliases(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            modules = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for module in modules:
                if module.split(".")[0] in _PICKLE_MODULES:
                    found.append(f"{filename}:{node.lineno}: imports {module}")
        elif isinstance(node, ast.Call):
            target = _dotted(node.func, aliases)
            if target == "torch.load" and not _keyword_is_true(node, "weights_only"):
                found.append(f"{filename}:{node.lineno}: torch.load without weights_only=True")
            elif target == "numpy.load" and any(k.arg == "allow_pickle" for k in node.keywords):
                if not any(
                    k.arg == "allow_pickle" and isinstance(k.value, ast.Constant) and k.value.value is False
                    for k in node.keywords
                ):
                    found.append(f"{filename}:{node.lineno}: numpy.load with allow_pickle")
            elif target in {"pandas.read_pickle", "pandas.io.pickle.read_pickle"}:
                found.append(f"{filename}:{node.lineno}: pandas.read_pickle")
    return found


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("import pickle\n", "imports pickle"),
        ("import pickle as p\np.loads(b'')\n", "imports pickle"),
        ("from joblib import load\n", "imports joblib"),
        ("import torch\ntorch.load('m.pt')\n", "torch.load without weights_only=True"),
        ("import torch as t\nt.load('m.pt', weights_only=False)\n", "torch.load without weights_only=True"),
        ("from torch import load\nload('m.pt', weights_only=flag)\n", "torch.load without weights_only=True"),
        ("import numpy as np\nnp.load('a.npy', allow_pickle=True)\n", "numpy.load with allow_pickle"),
        ("import pandas as pd\npd.read_pickle('x')\n", "pandas.read_pickle"),
    ],
)
def test_the_walker_finds_each_way_of_unpickling(source: str, expected: str) -> None:
    sites = unpickling_sites(source)
    assert len(sites) == 1 and expected in sites[0], sites


def test_the_walker_accepts_safe_loading() -> None:
    safe = (
        '"""Docstrings may say pickle and torch.load( freely."""\n'
        "import numpy as np\nimport torch\n"
        "torch.load('m.pt', weights_only=True)\nnp.load('a.npy')\nnp.load('a.npy', allow_pickle=False)\n"
    )
    assert unpickling_sites(safe) == []


def test_no_unpickling_anywhere_in_the_package() -> None:
    sources = sorted(PACKAGE.rglob("*.py"))
    assert sources, PACKAGE
    found = [site for path in sources for site in unpickling_sites(path.read_text(), str(path.relative_to(PACKAGE)))]
    assert found == []
