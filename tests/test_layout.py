"""The layout of DESIGN.md ("who may import whom"), read statically from the source.

Every ``import`` and ``from ... import`` in a file counts, wherever it stands: a lazy import
inside a function that closes a circle is still a circle.  Arrows run one way,
``studies -> hitl, oracles -> sim``:

* ``sim`` imports none of ``hitl``, ``oracles``, ``studies`` (the world knows nothing of learning);
* ``hitl`` imports neither ``oracles`` nor ``studies`` (the learner sees a user only through answers);
* ``oracles`` imports nothing of ``studies`` and nothing of ``hitl`` but ``hitl.feedback`` (a user
  never sees the learner); what that interface loads in turn counts too;
* no circle of imports between modules, inside a package too.

A package's ``__init__.py`` is the module named by the package: its imports are the package's,
and ``import hitl`` or ``from hitl import name`` (a name, not a submodule) imports ``hitl``.
"""
import ast
import textwrap
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "hitl", "oracles", "studies")


def import_graph(root: Path, packages=PACKAGES) -> dict[str, dict[str, str]]:
    """``{module: {imported project module: "file:line" of its first import}}``.

    Parses every ``.py`` file of ``packages`` under ``root`` with ``ast`` (nothing is run) and
    counts every import statement in it, at any depth.  Relative imports are resolved, and
    ``from pkg import x`` goes to the submodule ``pkg.x`` if there is one, else to ``pkg``.
    Imports of anything outside the project are left out."""
    files = {}
    for package in packages:
        # packages last: a package shadows a module of its name, as on import
        for path in sorted((root / package).rglob("*.py"), key=lambda p: (p.name == "__init__.py", p)):
            parts = path.relative_to(root).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def known(name):  # the longest prefix of a dotted name that is a project module
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for module, path in files.items():
        package = (module if path.name == "__init__.py" else module.rpartition(".")[0]).split(".")
        edges = graph[module] = {}
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [known(alias.name) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # from . import x, from ..a import b
                    base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else known(base) for a in node.names]
            else:
                continue
            for target in targets:
                if target and target != module:
                    edges.setdefault(target, f"{path.relative_to(root)}:{node.lineno}")
    return graph


def shortest_chain(graph, source, target):
    """The shortest import chain ``[source, ..., target]`` (at least one import), or None."""
    parent, todo = {}, deque([source])
    while todo:
        here = todo.popleft()
        for nxt in sorted(graph.get(here, ())):
            if nxt in parent:
                continue
            parent[nxt] = here
            if nxt == target:
                chain = [target, here]
                while chain[-1] != source:
                    chain.append(parent[chain[-1]])
                return chain[::-1]
            todo.append(nxt)
    return None


def import_cycles(graph) -> list[list[str]]:
    """One shortest circle ``[a, b, ..., a]`` through every module that lies on one, no repeats."""
    cycles = {}
    for module in sorted(graph):
        chain = shortest_chain(graph, module, module)
        if chain:
            cycles.setdefault(frozenset(chain), chain)
    return list(cycles.values())


def loads(graph, module) -> set[str]:
    """Every project module that importing ``module`` runs: its imports, theirs, and so on, and
    the packages above each (a package's ``__init__`` runs before its submodules)."""
    seen, todo = set(), [module]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += [m.rsplit(".", k)[0] for k in range(1, m.count(".") + 1)] + list(graph.get(m, ()))
    return seen


FEEDBACK_INTERFACE = {"hitl", "hitl.feedback"}  # all of hitl that oracles may load


def forbidden(importer: str, target: str) -> bool:
    """DESIGN.md's arrows: may module ``importer`` not import module ``target``?"""
    src, dst = importer.split(".")[0], target.split(".")[0]
    return {
        "sim": dst in ("hitl", "oracles", "studies"),
        "hitl": dst in ("oracles", "studies"),
        "oracles": dst == "studies" or (dst == "hitl" and target not in FEEDBACK_INTERFACE),
    }.get(src, False)


def layer_violations(graph) -> list[str]:
    """``"file:line: a imports b"`` for each import against the arrows; an import of the feedback
    interface is reported too when what it loads is against them."""
    found = []
    for module, edges in sorted(graph.items()):
        for target, where in sorted(edges.items()):
            if forbidden(module, target):
                found.append(f"{where}: {module} imports {target}")
            elif module.split(".")[0] == "oracles" and target.split(".")[0] == "hitl":
                leaked = sorted(m for m in loads(graph, target) if forbidden(module, m))
                if leaked:
                    found.append(f"{where}: {module} imports {target}, which loads {', '.join(leaked)}")
    return found


def describe(graph, chain) -> str:
    """``a -> b (a's file:line) -> ...``: a cycle as the import lines that make it."""
    return chain[0] + "".join(f"\n    -> {b:<28} ({graph[a][b]})" for a, b in zip(chain, chain[1:]))


# ---------------------------------------------------------------- the project itself

def test_the_walker_sees_the_whole_project():
    graph = import_graph(ROOT)
    for package in PACKAGES:
        assert package in graph, f"no {package}/__init__.py under {ROOT}"
        assert sum(m.startswith(package + ".") for m in graph) >= 2, package
    for package in ("hitl", "oracles", "studies"):  # every upper layer stands on sim
        assert any(t.startswith("sim.") for m, e in graph.items() if m.startswith(package) for t in e), package


def test_no_import_cycles():
    graph = import_graph(ROOT)
    cycles = import_cycles(graph)
    assert not cycles, f"{len(cycles)} import cycle(s) (lazy imports count):\n" + "\n".join(
        describe(graph, c) for c in cycles)


def test_packages_import_only_as_design_md_allows():
    violations = layer_violations(import_graph(ROOT))
    assert not violations, "imports against DESIGN.md's arrows (studies -> hitl, oracles -> sim):\n" + "\n".join(
        violations)


# ---------------------------------------------------------------- the walker, on synthetic trees

def write_tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(textwrap.dedent(text), encoding="utf-8")
    return root


def test_a_cycle_through_relative_and_from_package_imports_is_found(tmp_path):
    root = write_tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from . import b\n",  # from pkg import submodule -> pkg.b
        "pkg/b.py": "import os\nfrom pkg.sub.c import f\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/c.py": "from ..a import g\n\ndef f():\n    pass\n",  # relative, two levels
    })
    graph = import_graph(root, ["pkg"])
    assert graph["pkg.a"] == {"pkg.b": "pkg/a.py:1"}
    assert graph["pkg.b"] == {"pkg.sub.c": "pkg/b.py:2"}  # os is not the project's
    assert import_cycles(graph) == [["pkg.a", "pkg.b", "pkg.sub.c", "pkg.a"]]
    assert "pkg/sub/c.py:1" in describe(graph, import_cycles(graph)[0])


def test_a_lazy_import_that_closes_a_circle_is_found(tmp_path):
    root = write_tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/world.py": "from pkg.learner import Learner\n",
        "pkg/learner.py": """\
            class Learner:
                def act(self):
                    if True:
                        from pkg import world  # lazy, nested: still a circle
                        return world
            """,
    })
    graph = import_graph(root, ["pkg"])
    assert graph["pkg.learner"] == {"pkg.world": "pkg/learner.py:4"}
    assert import_cycles(graph) == [["pkg.learner", "pkg.world", "pkg.learner"]]


def test_a_clean_tree_passes(tmp_path):
    root = write_tree(tmp_path, {
        "pkg/__init__.py": "from .api import run\n__all__ = ['run']\n",  # re-export: not a circle
        "pkg/api.py": "from . import core\nimport pkg.util as u\n\ndef run():\n    from pkg.core import step\n",
        "pkg/core.py": "import numpy as np\nfrom pkg.util import helper\n",
        "pkg/util.py": "from os import path\n\ndef helper():\n    pass\n",
        "app/__init__.py": "",
        "app/main.py": "from pkg import run\nimport pkg.core\n",  # a name of pkg/__init__ -> pkg
        "app/old.py": "import app.main\n",  # shadowed by the package app.old, as on import
        "app/old/__init__.py": "",
    })
    graph = import_graph(root, ["pkg", "app"])
    assert graph["pkg"] == {"pkg.api": "pkg/__init__.py:1"}
    assert graph["pkg.api"] == {"pkg.core": "pkg/api.py:1", "pkg.util": "pkg/api.py:2"}
    assert graph["app.main"] == {"pkg": "app/main.py:1", "pkg.core": "app/main.py:2"}
    assert graph["app.old"] == {}
    assert import_cycles(graph) == []


def test_arrows_against_design_md_are_reported_with_their_lines(tmp_path):
    root = write_tree(tmp_path, {
        **{f"{p}/__init__.py": "" for p in PACKAGES},
        "sim/world.py": "def write():\n    from hitl.train import fit\n",  # lazy: still counts
        "hitl/feedback.py": "from sim import world\n",
        "hitl/train.py": "from hitl.feedback import Answer\nfrom sim.world import write\n",
        "oracles/user.py": "from hitl.feedback import Answer\nfrom sim.world import write\n",
        "oracles/peek.py": "import hitl.train\n",
        "studies/run.py": "import hitl.train, oracles.user, sim.world\n",
    })
    graph = import_graph(root)
    assert layer_violations(graph) == [
        "oracles/peek.py:1: oracles.peek imports hitl.train",
        "oracles/user.py:1: oracles.user imports hitl.feedback, which loads hitl.train",  # through sim
        "sim/world.py:2: sim.world imports hitl.train",
    ]
    (root / "sim/world.py").write_text("def write():\n    pass\n")
    (root / "oracles/peek.py").unlink()
    assert layer_violations(import_graph(root)) == []  # and studies may import everything
    # hitl's __init__ runs whenever hitl.feedback is imported: what it imports, oracles loads
    write_tree(root, {"hitl/__init__.py": "from hitl.config import Settings\n", "hitl/config.py": ""})
    assert layer_violations(import_graph(root)) == [
        "oracles/user.py:1: oracles.user imports hitl.feedback, which loads hitl.config"]


def test_ci_runs_the_readme_test_command_verbatim():
    """.ci/run installs the browser, then runs the README's test command verbatim (a person's run
    and CI's agree), then the linter; the README's command needs no root."""
    readme = (ROOT / "README.md").read_text()
    commands = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
                if ln.strip() and not ln.startswith("#") and not ln.startswith(("set ", "cd "))]
    assert len(commands) == 3, commands
    browser, tests, lint = commands
    assert "apt-get install -y -q chromium" in browser
    assert f"    {tests}\n" in readme and tests.endswith("python -m pytest")
    assert "apt-get" not in tests and "sudo" not in tests
    assert lint == "ruff check ."
