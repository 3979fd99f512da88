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


def test_readme_layout_names_every_module():
    """The layout block names every module of both packages and every experiment script (a newcomer
    finds each concept by its name)."""
    text = README.read_text()
    layout = text.split("## Layout", 1)[1].split("```", 2)[1]
    root = README.parent
    files = [p for pkg in ("src/reach", "src/contingency") for p in (root / pkg).rglob("*.py")
             if p.name != "__init__.py"]
    files += list((root / "experiments").glob("*.py")) + list((root / "experiments" / "benchmarks").glob("*.py"))
    missing = sorted(str(p.relative_to(root)) for p in files if p.name not in layout)
    assert not missing, f"README layout does not name: {missing}"
