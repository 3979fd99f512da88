"""README's promises: the reach example runs and prints what its comments say; the two set-up commands."""
import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_reach_example_runs_and_says_what_it_claims():
    text = README.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], "README.md", "exec"), {})
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("delta 0.2: worst-case TTL inf s")
    assert lines[1].startswith("delta 0.3: worst-case TTL 0.2 s")
    assert lines[2] == "best-case TTL: 0.2 s"


def test_readme_has_exactly_two_setup_commands_and_ci_runs_the_test_one():
    text = README.read_text()
    setup = text.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    cmds = re.findall(r"```bash\n(.*?)\n```", setup, flags=re.S)
    assert len(cmds) == 2
    assert "contingency table --quick" in cmds[0]
    ci = (README.parent / ".ci" / "run").read_text()
    assert cmds[1].strip() in ci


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


def test_readme_layout_names_every_module():
    """The layout block names every module of both packages and every experiment script, each in its
    folder (a newcomer finds each concept by its name), and nothing that does not exist."""
    text = README.read_text()
    layout = text.split("## Layout", 1)[1].split("```", 2)[1]
    root = README.parent
    files = [p for pkg in ("src/reach", "src/contingency") for p in (root / pkg).rglob("*.py")
             if p.name != "__init__.py"]
    files += list((root / "experiments").glob("*.py")) + list((root / "experiments" / "benchmarks").glob("*.py"))
    named = layout_paths(layout)
    missing = sorted(str(p.relative_to(root)) for p in files if str(p.relative_to(root)) not in named)
    assert not missing, f"README layout does not name: {missing}"
    stale = sorted(p for p in named if p.startswith(("src/", "experiments/")) and not (root / p).exists())
    assert not stale, f"README layout names files that do not exist: {stale}"
