"""README's promises: the two set-up commands, the quick table's numbers, short and self-contained.

``python tests/test_readme.py TABLE.json`` compares the README's table with the output of a real
``contingency table --quick --json`` run (CI does this); the tests compare it with the recorded run in
``tests/data/quick_table.json`` (``python tests/test_readme.py --record TABLE.json`` refreshes it)."""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RECORDED = ROOT / "tests" / "data" / "quick_table.json"


def readme_table_rows(text: str) -> list[dict]:
    """The rows of the README's quick table: planner, prior, numbers (m, %), '-' = None."""
    section = text.split("## What the main command prints", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 7 or cells[0] in ("planner", "") or set(cells[0]) <= set("-:"):
            continue

        def num(c: str) -> tuple[float, float] | None:
            m = re.fullmatch(r"(-?\d+\.\d+) m \((\d+\.\d+)\)", c)
            return None if c == "-" else (float(m.group(1)), float(m.group(2)))

        rows.append({"planner": cells[0], "prior": cells[1], "efficiency": num(cells[2]),
                     "paper_efficiency": num(cells[3]), "safety": num(cells[4]), "paper_safety": num(cells[5]),
                     "collision_rate": float(cells[6].rstrip("%")) / 100})
    return rows


def table_mismatches(text: str, table: dict) -> list[str]:
    """Where the README's table differs from ``table`` (the JSON of ``contingency table --quick``),
    compared as the table prints them (2 decimals; collision rates in whole percent)."""
    readme = {(r["planner"], r["prior"]): r for r in readme_table_rows(text)}
    out = []
    if len(readme) != len(table["rows"]):
        out.append(f"README has {len(readme)} rows, the run {len(table['rows'])}")
    for row in table["rows"]:
        key = (row["planner"], row["prior"])
        r = readme.get(key)
        if r is None:
            out.append(f"README has no row {key}")
            continue
        pairs = [("efficiency", "efficiency_mean_m", "efficiency_std_m"),
                 ("paper_efficiency", "paper_efficiency_mean_m", "paper_efficiency_std_m"),
                 ("safety", "safety_mean_m", "safety_std_m"),
                 ("paper_safety", "paper_safety_mean_m", "paper_safety_std_m")]
        for name, mean, std in pairs:
            want = None if row.get(mean) is None else (round(row[mean], 2), round(row[std], 2))
            if r[name] != want:
                out.append(f"{key} {name}: README {r[name]}, run {want}")
        if round(r["collision_rate"] * 100) != round(row["collision_rate"] * 100):
            out.append(f"{key} collision rate: README {r['collision_rate']:.0%}, run {row['collision_rate']:.0%}")
    return out


def test_readme_has_exactly_two_setup_commands_and_ci_runs_the_test_one():
    text = README.read_text()
    setup = text.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    cmds = re.findall(r"```bash\n(.*?)\n```", setup, flags=re.S)
    assert cmds == [
        'python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/contingency table --quick',
        'python3 -m venv .venv && .venv/bin/pip install -q -e ".[test]" && .venv/bin/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile',
    ]
    ci = (ROOT / ".ci" / "run").read_text()
    assert cmds[1].strip() in ci


def test_readme_quick_table_is_the_recorded_run():
    table = json.loads(RECORDED.read_text())
    rows = readme_table_rows(README.read_text())
    assert len(rows) == 10 and table["episodes_total"] == 160 and table["failures"] == 0
    assert table_mismatches(README.read_text(), table) == []


def test_table_check_can_fail():
    table = json.loads(RECORDED.read_text())
    table["rows"][2] = {**table["rows"][2], "collision_rate": 0.0, "safety_mean_m": 3.0}
    bad = table_mismatches(README.read_text(), table)
    assert len(bad) == 2 and "('heuristic', 'incorrect')" in bad[0]


def test_readme_is_short_and_names_nothing_outside_the_repository():
    text = README.read_text()
    assert len(text.splitlines()) <= 200
    assert "shared/" not in text and "../" not in text and "/work/" not in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):  # every relative link exists
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target


KEPT = ("planner", "prior", "episodes", "efficiency_mean_m", "efficiency_std_m", "safety_mean_m", "safety_std_m",
        "collision_rate", "paper_efficiency_mean_m", "paper_efficiency_std_m", "paper_safety_mean_m",
        "paper_safety_std_m", "failures", "planner_failures_total", "fallbacks_total")


def record(table: dict) -> dict:
    """The fixture's content from the JSON of ``contingency table --quick --json``."""
    return {"command": "contingency table --quick --json", "code_version": table.get("code_version"),
            "episodes_total": table["episodes_total"], "failures": table["failures"],
            "rows": [{k: r.get(k) for k in KEPT} for r in table["rows"]]}


if __name__ == "__main__":  # python tests/test_readme.py [--record] TABLE.json
    if sys.argv[1] == "--record":  # after a change of numbers: refresh the fixture (then the README's table)
        RECORDED.write_text(json.dumps(record(json.loads(Path(sys.argv[2]).read_text())), indent=1) + "\n")
        sys.exit(0)
    problems = table_mismatches(README.read_text(), json.loads(Path(sys.argv[1]).read_text()))
    for p in problems:
        print(f"README table differs from the run: {p}", file=sys.stderr)
    sys.exit(1 if problems else 0)
