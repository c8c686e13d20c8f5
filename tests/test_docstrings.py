"""numpydoc on the public API (issue 19, item 8): every parameter named, every result said.

The scope is every module of ``safety``, ``gateway``, ``bci``, ``eog`` and ``plant_sim``. A
public function or method that takes arguments must have a ``Parameters`` section naming each
of them, and one that returns something a ``Returns`` section. Units go in brackets (``[s]``,
``[mA]``): the style guide's rule, checked where a parameter's name carries one.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safety", "gateway", "bci", "eog", "plant_sim")
SCOPE = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))
"""Every module of the five packages (issue 19, item 8: the scope grew module by module)."""
UNIT_SUFFIX = {"_s": "[s]", "_ns": "[ns]", "_hz": "[Hz]", "_mA": "[mA]", "_us": "[us]",
               "_rad": "[rad]", "_rad_s": "[rad/s]", "_rpm": "[rpm]"}
SKIP = {"main", "add_parser", "add_parsers"}


def _public_callables(path: Path) -> list[tuple[str, ast.FunctionDef]]:
    tree = ast.parse(path.read_text())
    out: list[tuple[str, ast.FunctionDef]] = []

    def visit(body: list[ast.stmt], prefix: str) -> None:
        for n in body:
            if isinstance(n, ast.ClassDef) and not n.name.startswith("_"):
                visit(n.body, f"{prefix}{n.name}.")
            elif isinstance(n, ast.FunctionDef) and not n.name.startswith("_") \
                    and n.name not in SKIP \
                    and not any(isinstance(d, ast.Name) and d.id == "property"
                                for d in n.decorator_list):
                out.append((prefix + n.name, n))

    visit(tree.body, "")
    return out


def _arguments(fn: ast.FunctionDef) -> list[str]:
    a = fn.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs if x.arg not in ("self", "cls")]
    if a.vararg:
        names.append("*" + a.vararg.arg)
    if a.kwarg:
        names.append("**" + a.kwarg.arg)
    return names


def _section(doc: str, title: str) -> str | None:
    m = re.search(rf"^{title}\n-+\n(.*?)(?=^\w[\w ]*\n-+\n|\Z)", doc, re.S | re.M)
    return m.group(1) if m else None


def _problems(path: Path, root: Path = ROOT) -> list[str]:
    found = []
    for name, fn in _public_callables(path):
        where = f"{path.relative_to(root)}:{fn.lineno} {name}"
        doc = ast.get_docstring(fn) or ""
        args = _arguments(fn)
        if args:
            params = _section(doc, "Parameters")
            if params is None:
                found.append(f"{where}: no Parameters section")
            else:
                listed = [n for group in re.findall(r"^(\*{0,2}\w+(?:, \*{0,2}\w+)*)(?: :|$)",
                                                    params, re.M) for n in group.split(", ")]
                for arg in args:
                    if arg not in listed:
                        found.append(f"{where}: parameter {arg} not documented")
                    elif (suffix := next((s for s in sorted(UNIT_SUFFIX, key=len, reverse=True)
                                          if arg.endswith(s)), None)) is not None:
                        entry = params.split(arg, 1)[1].split("\n\n")[0]
                        if UNIT_SUFFIX[suffix] not in entry and "[" not in entry:
                            found.append(f"{where}: {arg} has no unit in brackets")
        returns = fn.returns
        says_nothing = returns is None or (isinstance(returns, ast.Constant)
                                           and returns.value is None)
        if args and not says_nothing and _section(doc, "Returns") is None \
                and _section(doc, "Yields") is None:
            found.append(f"{where}: no Returns section")
    return found


@pytest.mark.parametrize("path", SCOPE, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_public_api_says_its_parameters_and_results(path: Path) -> None:
    problems = _problems(path)
    assert not problems, "\n".join(problems)


def test_the_check_catches_an_undocumented_parameter(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text('def f(delay_s: float, n: int) -> int:\n    """Do.\n\n    Parameters\n'
                   '    ----------\n    delay_s : float\n        A delay.\n    """\n'
                   '    return n\n')
    problems = [p.split(": ", 1)[1] for p in _problems(bad, tmp_path)]
    assert problems == ["delay_s has no unit in brackets", "parameter n not documented",
                        "no Returns section"]

