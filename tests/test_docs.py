"""The documentation cannot rot: the getting-started page's snippets run, its commands parse, the API is covered.

- Every fenced ``python`` block of ``docs/getting-started.md`` runs as written, top to bottom in one namespace
  (as a reader would paste them), in a fresh working directory.
- Every ``recede ...`` command in the ``bash`` blocks of every page parses against the real command line
  (commands, options and choices exist), without running it.
- Every name of ``recede.__all__`` is documented by one of the ``::: identifier`` blocks of ``docs/api/``.

The site itself (links, references, anchors) is checked by ``mkdocs build --strict`` in ``.ci/run``.
"""

from __future__ import annotations

import importlib
import re
import shlex
from pathlib import Path

import click
import pytest
import torch

import recede

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGE = DOCS / "getting-started.md"
_FENCE = re.compile(r"^```(\w+)[^\n]*\n(.*?)^```", re.MULTILINE | re.DOTALL)


def _blocks(path: Path, lang: str) -> list[str]:
    return [body for kind, body in _FENCE.findall(path.read_text(encoding="utf-8")) if kind == lang]


def _recede_commands(path: Path) -> list[list[str]]:
    commands = []
    for body in _blocks(path, "bash"):
        for line in body.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                argv = shlex.split(part, comments=True)
                if argv and argv[0] == "recede":
                    commands.append(argv[1:])
    return commands


def test_getting_started_has_snippets():
    assert len(_blocks(PAGE, "python")) >= 5
    assert len(_recede_commands(PAGE)) >= 5


def test_getting_started_python_snippets_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    namespace: dict = {"__name__": "__docs__"}
    try:
        for i, code in enumerate(_blocks(PAGE, "python")):
            exec(compile(code, f"{PAGE.name}[python block {i}]", "exec"), namespace)
    finally:
        torch.set_num_threads(threads)
        agent = namespace.get("agent")
        if agent is not None:
            agent.close()
    assert (tmp_path / "runs" / "docs-pets" / "metrics.csv").is_file()


def _parse(argv: list[str]) -> None:
    from recede.cli import cli

    command: click.Command = cli
    ctx = command.make_context("recede", list(argv))
    while isinstance(command, click.Group):
        protected = ctx._protected_args if hasattr(ctx, "_protected_args") else ctx.protected_args  # click < 8.2
        rest = [*protected, *ctx.args]
        if not rest:
            return
        name, command, args = command.resolve_command(ctx, rest)
        ctx = command.make_context(name, args, parent=ctx)


PAGES = sorted(DOCS.rglob("*.md"))
COMMANDS = [(page, argv) for page in PAGES for argv in _recede_commands(page)]


@pytest.mark.parametrize(("page", "argv"), COMMANDS, ids=[f"{p.stem}: {' '.join(a)}" for p, a in COMMANDS])
def test_documented_commands_parse(page, argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # the run directories the page's train commands write, for the commands that read them (recede eval RUN)
    for other in _recede_commands(page):
        if "--out" in other:
            (tmp_path / other[other.index("--out") + 1]).mkdir(parents=True, exist_ok=True)
    _parse(argv)


def test_parse_rejects_a_wrong_command():
    with pytest.raises(click.UsageError):
        _parse(["plan", "--planner", "no-such-planner"])


def _documented() -> list[str]:
    return [m for page in sorted((DOCS / "api").glob("*.md"))
            for m in re.findall(r"^::: ([\w.]+)", page.read_text(encoding="utf-8"), re.MULTILINE)]


def _module_or_none(path: str):
    try:
        return importlib.import_module(path)
    except ImportError:
        return None


def test_every_public_name_is_in_the_api_reference():
    documented = set(_documented())
    modules = [m for m in map(_module_or_none, documented) if m is not None]
    missing = [name for name in recede.__all__
               if not any(d.endswith(f".{name}") for d in documented)
               and not any(name in getattr(m, "__all__", ()) for m in modules)]
    assert not missing, f"public names with no page in docs/api/: {missing}"
