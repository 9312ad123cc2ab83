"""Nothing in ``mbw/`` is unreachable: every public function and method has a caller, counted
from the roots (the commands, the configs' classes, module-level code, the hooks that Lightning,
PyTorch and Python call), with the tests and benchmarks left out. Read with ``ast``.

The count is by name: a function is reached when a reached body (or a root) names it, as a call,
an attribute, a reference or a string (``getattr``, routes). Two functions with one name are
reached together, so the test can miss dead code, but what it reports has no caller by any name.
``python tests/test_reachable.py`` prints the unreached functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: unreached on purpose, each with its reason. A new entry needs one too.
ALLOWED = {
    # Public library API that no command calls; each is a building block a user's script calls.
    # blocks until the prior's training thread ends: only tests/label call it; mbw label does not wait
    # at shutdown (the prior holds nothing to save, and waiting would hold up Ctrl-C)
    "mbw.label.priors.PriorService.wait",
    # a new detector for a skeleton: benchmarks/detector*.py and label.py, and the tests (tests/cli/test_predict.py,
    # tests/reliability/test_bad_input.py) build one; mbw fit builds its detector through LightningCLI's links
    "mbw.models.detector.KeypointDetector.from_skeleton",
    # test and benchmark data: synthetic labels with known left/right swaps, for mbw.swaps (tests/test_swaps.py and
    # benchmarks/swaps.py --synthetic build them; no command does)
    "mbw.synth.swaps.swap_scene",
}


def _framework_names() -> set[str]:
    """Methods that Lightning, PyTorch or pickle call by name (hooks, ``forward``, ...)."""
    import pickle

    import lightning as L
    import torch
    from lightning.pytorch.cli import LightningCLI
    from lightning.pytorch.loggers import Logger
    from torch.utils.data import Dataset

    names: set[str] = set()
    for cls in (L.LightningModule, L.LightningDataModule, L.Callback, LightningCLI, Logger, Dataset,
                torch.nn.Module, pickle.Unpickler):
        names |= set(dir(cls))
    # LightningCLI runs before_<subcommand> and after_<subcommand>
    return names | {f"{when}_{sub}" for sub in LightningCLI.subcommands() for when in ("before", "after")}


def _names(nodes: list[ast.AST]) -> set[str]:
    """Every name, attribute and identifier-like string constant in ``nodes`` (and below), except
    docstrings and the strings of ``__all__`` (a claim, not a use)."""
    out: set[str] = set()
    skip: set[int] = set()  # docstrings and ``__all__``
    for top in nodes:
        for n in ast.walk(top):
            if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant):
                skip.add(id(n.value))
            elif isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets):
                skip |= {id(x) for x in ast.walk(n.value)}
    for top in nodes:
        for n in ast.walk(top):
            if id(n) in skip:
                continue
            if isinstance(n, ast.Name):
                out.add(n.id)
            elif isinstance(n, ast.Attribute):
                out.add(n.attr)
            elif isinstance(n, ast.Constant) and isinstance(n.value, str):
                out |= {w for w in n.value.replace(".", " ").split() if w.isidentifier()}
    return out


def _without_defs(node: ast.AST) -> list[ast.AST]:
    """The statements of a module or class body that are not function definitions (classes are
    opened: their fields, decorators and bases run at import)."""
    out: list[ast.AST] = []
    for ch in getattr(node, "body", []):
        if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out += [*ch.decorator_list, *ch.args.defaults, *ch.args.kw_defaults]
            if ch.returns is not None:
                out.append(ch.returns)
        elif isinstance(ch, ast.ClassDef):
            out += [*ch.decorator_list, *ch.bases, *ch.keywords, *_without_defs(ch)]
        else:
            out.append(ch)
    return [n for n in out if n is not None]


def unreached() -> list[str]:
    """Qualified names of the public functions and methods of ``mbw/`` no root reaches."""
    framework = _framework_names()
    defs: dict[str, tuple[str, ast.AST]] = {}  # qualified name -> (name, its def)
    roots: set[str] = set()
    for path in sorted((ROOT / "mbw").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        roots |= _names(_without_defs(tree))

        def collect(node: ast.AST, prefix: str) -> None:
            for ch in getattr(node, "body", []):
                if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    defs[f"{prefix}.{ch.name}"] = (ch.name, ch)
                elif isinstance(ch, ast.ClassDef):
                    collect(ch, f"{prefix}.{ch.name}")

        collect(tree, module)
    # the commands: every subcommand module's add_arguments and run, and the configs' classes
    roots |= {"add_arguments", "run", "main"}
    for conf in (ROOT / "conf").rglob("*.yaml"):
        roots |= {w for w in conf.read_text().replace(".", " ").replace(":", " ").split() if w.isidentifier()}
    reached = set(roots) | {n for n, _ in defs.values() if n in framework or n.startswith("__")}
    done: set[str] = set()
    while True:
        new = [q for q, (n, _) in defs.items() if n in reached and q not in done]
        if not new:
            break
        for q in new:
            done.add(q)
            reached |= _names([defs[q][1]])
    return sorted(q for q, (n, _) in defs.items() if q not in done and not n.startswith("_"))


def _allowed(name: str) -> bool:
    return any(name == a or (a.endswith(".*") and name.startswith(a[:-1])) for a in ALLOWED)


def test_every_public_function_of_the_package_is_reached():
    missing = [q for q in unreached() if not _allowed(q)]
    assert not missing, "no caller from any command or config: " + ", ".join(missing)


def test_the_allow_list_holds_only_unreached_functions():
    """An allowed name that became reachable (or was removed) leaves the list."""
    left = unreached()
    stale = [a for a in ALLOWED if not any(a == q or (a.endswith(".*") and q.startswith(a[:-1])) for q in left)]
    assert not stale, stale


if __name__ == "__main__":
    print("\n".join(unreached()))
