"""The README works as written: its Python example runs, every command it shows names a real
command and real options, and it stays a page a newcomer reads in five minutes."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def test_the_readme_is_short():
    assert len(README.splitlines()) <= 250


@pytest.mark.slow
def test_the_plug_in_example_runs(tmp_path):
    """The README's example (a rater from outside the package, the descriptor H, Algorithm 2),
    run as a user would, from a folder outside the repository."""
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) == 1
    (tmp_path / "example.py").write_text(blocks[0])
    out = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env={"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin",
                              "WRITING_LAB_CACHE": str(ROOT / ".cache" / "writing-lab")})
    assert out.returncode == 0, out.stderr[-2000:]
    means = [float(x) for x in re.findall(r"\d+\.\d+", out.stdout)]
    assert len(means) == 2 and all(0.0 <= m <= 1.0 for m in means)  # the two runs' mean ink


def main_of(module: str):
    import importlib

    mod = importlib.import_module(module)
    return mod.main if hasattr(mod, "main") else importlib.import_module(module + ".__main__").main


def test_every_command_the_readme_shows_parses(monkeypatch):
    """Each ``python -m MODULE --options`` the README shows names a module with a ``main`` and
    options its parser knows (parsed, nothing run)."""
    import argparse

    joined = re.sub(r"\\\n\s*", " ", README)  # a command continued on the next line, as one
    shown = re.findall(r"^ +python -m ([\w.]+)([^#\n]*)", joined, re.M)
    shown += re.findall(r"`python -m ([\w.]+)([^`]*)`", README)
    shown = [(m, rest) for m, rest in shown if m != "pytest"]
    assert len(shown) >= 10

    class Parsed(Exception):
        pass

    def parse(self, args=None, namespace=None):
        _, unknown = self.parse_known_args(args, namespace)
        raise Parsed(unknown)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse)
    for module, rest in shown:
        argv = rest.replace("&&", " ").split()
        try:
            main_of(module)(argv)
        except Parsed as got:
            assert got.args[0] == [], (module, got.args[0])
        else:
            raise AssertionError(f"{module}: main did not parse {argv}")


def test_every_option_the_docs_show_is_an_option_of_its_command(monkeypatch):
    """The commands of docs/*.md name real options (a synopsis's ``[--x X]`` and a command shown
    without its required options count too: only unknown options fail)."""
    import argparse

    class Parsed(Exception):
        pass

    def parse(self, args=None, namespace=None):
        _, unknown = self.parse_known_args([a.strip("[]") for a in (args or [])], namespace)
        raise Parsed([u for u in unknown if u.startswith("--")])

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse)
    checked = 0
    for page in sorted((ROOT / "docs").glob("*.md")):
        text = re.sub(r"\\\n\s*", " ", page.read_text())
        shown = re.findall(r"^\s*python -m ([\w.]+)([^#\n`]*)", text, re.M)
        shown += re.findall(r"`python -m ([\w.]+)([^`]*)`", text)
        for module, rest in shown:
            if module == "pytest" or "--" not in rest:
                continue
            argv = [a for a in rest.replace("&&", " ").split() if "|" not in a]
            try:
                main_of(module)(argv)
            except Parsed as got:
                assert got.args[0] == [], (page.name, module, got.args[0])
                checked += 1
            except SystemExit:  # a synopsis without an option's value, or a required one left out
                pass
    assert checked >= 20, checked
