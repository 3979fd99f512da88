"""The documentation's promises: the reach example runs and prints what it says; the layout names every
module; every `reach ...` / `contingency ...` command named in the README, the docs' code blocks and the
commands' own --help texts exists (run in-process with --help); every page is in the site's nav; no page
names a path outside the repository."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md"))


def test_reach_example_runs_and_says_what_it_claims():
    text = (DOCS / "reach.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "docs/reach.md has no python example"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], "docs/reach.md", "exec"), {})
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("delta 0.2: worst-case TTL inf s")
    assert lines[1].startswith("delta 0.3: worst-case TTL 0.2 s")
    assert lines[2] == "best-case TTL: 0.2 s"


def layout_paths(layout: str) -> set[str]:
    """Every ``*.py`` path the layout block names: a line starting at column 0 sets the root folder
    (``src/reach/``), ``name/ (...)`` opens a sub-folder, other parentheses are descriptions."""
    paths, root = set(), ""
    stack: list[str | None] = []
    for line in layout.splitlines():
        if line and not line[0].isspace():
            root, line, stack = line.split()[0], line[len(line.split()[0]):], []
        for m in re.finditer(r"(\w+)/ \(|\(|\)|([\w.]+\.py)\b", line):
            if m.group(1):
                stack.append(m.group(1))
            elif m.group(0) == "(":
                stack.append(None)
            elif m.group(0) == ")":
                stack.pop()
            else:
                paths.add(root + "".join(d + "/" for d in stack if d) + m.group(2))
    return paths


def test_layout_paths_reads_folders_and_descriptions():
    block = "src/p/   a.py (desc (x.py is not in a folder))  sub/ (b.py: more (c), deep/ (d.py))\n" \
            "         e.py\nother/   f.py"
    assert layout_paths(block) == {"src/p/a.py", "src/p/x.py", "src/p/sub/b.py", "src/p/sub/deep/d.py",
                                   "src/p/e.py", "other/f.py"}


def test_layout_names_every_module():
    """The layout block names every module of both packages and every experiment script, each in its
    folder (a newcomer finds each concept by its name), and nothing that does not exist."""
    text = (DOCS / "architecture.md").read_text()
    layout = text.split("## Layout", 1)[1].split("```", 2)[1]
    files = [p for pkg in ("src/reach", "src/contingency") for p in (ROOT / pkg).rglob("*.py")
             if p.name != "__init__.py"]
    files += list((ROOT / "experiments").glob("*.py")) + list((ROOT / "experiments" / "benchmarks").glob("*.py"))
    named = layout_paths(layout)
    missing = sorted(str(p.relative_to(ROOT)) for p in files if str(p.relative_to(ROOT)) not in named)
    assert not missing, f"docs/architecture.md layout does not name: {missing}"
    stale = sorted(p for p in named if p.startswith(("src/", "experiments/", "tests/", "examples/"))
                   and not (ROOT / p).exists())
    assert not stale, f"docs/architecture.md layout names files that do not exist: {stale}"


def test_every_page_is_in_the_nav_and_names_nothing_outside_the_repository():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in PAGES:
        assert f" {page.name}" in nav, f"{page.name} is not in mkdocs.yml's nav"
        text = page.read_text()
        for bad in ("shared/", "reference-setups", "/work/", "this session", "helper "):
            assert bad not in text, f"{page.name} mentions {bad!r}"


def _commands_in(text: str) -> list[list[str]]:
    """Command words (up to the first option) of every line or span of ``text`` that is a ``reach ...`` or
    ``contingency ...`` command (after an optional ``.venv/bin/`` and ``... &&``)."""
    out = []
    for line in text.splitlines():
        for part in line.split("&&"):
            part = re.sub(r"^\s*(?:\$ )?(?:\.\./)?(?:\.venv/bin/)?", "", part)
            m = re.match(r"(reach|contingency)((?: [a-z][a-z0-9|_-]*)*)(?:\s|$)", part)
            if m:
                out.append([m.group(1)] + m.group(2).split())
    return out


def _code(text: str) -> str:
    """Fenced code blocks and inline code spans of a markdown text."""
    blocks = re.findall(r"```(?:bash|text)?\n(.*?)```", text, flags=re.S)
    spans = re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    return "\n".join(blocks + spans)


def _help_texts() -> str:
    from contingency import cli as ccli
    from reach import cli as rcli

    texts = []
    for main, argv in ((rcli.main, ["ttl", "intersection"]), (rcli.main, ["validate", "intersection"]),
                       (rcli.main, ["plot", "intersection"]), (rcli.main, ["cache", "clear"]),
                       (ccli.main, ["run"]), (ccli.main, ["table"]), (ccli.main, ["list"])):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
            main(argv + ["--help"])
        texts.append(buf.getvalue())
    return "\n".join(texts)


def _all_commands() -> set[tuple[str, ...]]:
    sources = [_code(p.read_text()) for p in [*PAGES, ROOT / "README.md"]]
    found = set()
    for text in sources + [re.sub(r"\s+", " ", t) for t in re.findall(r"`([^`]+)`", _help_texts())]:
        for words in _commands_in(text):
            sub = tuple(w for w in words[1:] if "|" not in w)  # "planners|drivers|scenes": alternatives
            alternatives = [w for w in words[1:] if "|" in w]
            found.add((words[0], *sub))
            for alt in alternatives:
                for a in alt.split("|"):
                    found.add((words[0], *sub, a))
    return found


def test_every_named_command_exists():
    from contingency import cli as ccli
    from reach import cli as rcli

    commands = _all_commands()
    assert ("contingency", "table") in commands and ("reach", "ttl", "intersection") in commands
    assert ("contingency", "list", "planners") in commands and ("reach", "cache", "info") in commands
    for prog, *words in sorted(commands):
        main = rcli.main if prog == "reach" else ccli.main
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
            with pytest.raises(SystemExit) as e:
                main([*words, "--help"])
        assert e.value.code == 0, f"`{prog} {' '.join(words)} --help` failed: {err.getvalue()[-300:]}"


def test_help_texts_name_no_missing_command():
    text = _help_texts()
    assert "--list" not in text  # `contingency run --list` does not exist
    assert "straight,left,straight,left,right" not in text
    assert text.count("(default") > 20


def test_reach_ttl_intersection_help_differs_from_reach_ttl_help():
    from reach.cli import main

    def help_of(argv):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
            main(argv + ["--help"])
        return buf.getvalue()

    top, scen = help_of(["ttl"]), " ".join(help_of(["ttl", "intersection"]).split())
    assert top != scen and "--preset" in scen and "--preset" not in top and "intersection" in top
    assert "(default: 0.27)" in scen and "(default: 0.9)" in scen


def test_experiment_scripts_named_in_the_docs_exist():
    for page in [*PAGES, ROOT / "README.md"]:
        for script in re.findall(r"python (experiments/[\w/]+\.py)", page.read_text()):
            assert (ROOT / script).exists(), f"{page.name} names {script}, which does not exist"


def _documented_names() -> list[tuple[str, str]]:
    """(page, dotted name) of every `contingency.…` / `reach.…` name the docs and README write in backticks
    or in a ``from X import Y`` line."""
    out = set()
    for page in PAGES + [ROOT / "README.md"]:
        text = page.read_text()
        for m in re.finditer(r"`((?:contingency|reach)(?:\.[A-Za-z_][A-Za-z0-9_]*)+)", text):
            out.add((page.name, m.group(1)))
        for m in re.finditer(r"from ((?:contingency|reach)(?:\.[A-Za-z_0-9]+)*) import ([A-Za-z_0-9, ]+)", text):
            out |= {(page.name, f"{m.group(1)}.{n.strip()}") for n in m.group(2).split(",") if n.strip()}
    return sorted(out)


def _resolves(name: str) -> bool:
    import importlib

    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for a in parts[i:]:
            if not hasattr(obj, a):
                return False
            obj = getattr(obj, a)
        return True
    return False


def test_every_documented_python_name_imports():
    names = _documented_names()
    assert len(names) > 40  # the scan sees them
    bad = [f"{page}: {name}" for page, name in names if not _resolves(name)]
    assert not bad, bad
    assert not _resolves("contingency.episode.no_such_name")  # the check can fail


def test_every_python_snippet_of_the_docs_runs(tmp_path, monkeypatch):
    """Each ```python block of the pages runs as written (in a temporary folder)."""
    monkeypatch.chdir(tmp_path)
    blocks = [(p.name, b) for p in PAGES for b in re.findall(r"```python\n(.*?)```", p.read_text(), re.S)]
    assert blocks
    for page, code in blocks:
        with contextlib.redirect_stdout(io.StringIO()):
            exec(compile(code, f"{page} snippet", "exec"), {"__name__": "__snippet__"})
