"""The README's generated sections: the options table from the parameter declarations and the layout
from the packages' docstrings, so neither can drift from the code.

    python -m vascfem.app.docs            rewrite README.md's generated sections
    python -m vascfem.app.docs --check    exit 1 when README.md is out of date
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

from vascfem.pipeline import GROUPS
from vascfem.sizing.adapt import PARAMS as ADAPT

ROOT = Path(__file__).resolve().parents[2]
SECTIONS = ("options", "layout")


def options_table() -> str:
    """Return the markdown table of every declared parameter: flag / TOML key, default, valid values, meaning
    (`vascfem adapt`'s own too, their TOML keys in an [adapt] table)."""
    rows = ["| option (CLI / TOML key) | default | valid | meaning |", "|---|---|---|---|"]
    for group in sorted(GROUPS + (ADAPT,), key=lambda g: g.advanced):
        rows.append(f"| **{group.title}** | | | |")
        for p in group:
            valid = p.range_text() if p.type is not bool else "flag"
            rows.append(f"| `{p.flag}` / `{p.name}` | {_cell(p.default_text())} | {_cell(valid)} | {_cell(p.help)} |")
    return "\n".join(rows)


def layout_table() -> str:
    """Return the markdown table of the project's rooms: each package and top-level module with its docstring's summary."""
    rows = ["| where | what |", "|---|---|"]
    for path in sorted((ROOT / "vascfem").glob("*.py")):
        if path.name != "__init__.py":
            rows.append(f"| `vascfem/{path.name}` | {_cell(summary(path))} |")
    for folder in sorted(p for p in (ROOT / "vascfem").iterdir() if (p / "__init__.py").is_file()):
        modules = ", ".join(p.stem for p in sorted(folder.glob("*.py")) if p.name != "__init__.py")
        rows.append(f"| `vascfem/{folder.name}/` ({modules}) | {_cell(summary(folder / '__init__.py'))} |")
    for top in ("exporters", "verification"):
        rows.append(f"| `{top}/` | {_cell(summary(ROOT / top / '__init__.py'))} |")
    return "\n".join(rows)


def summary(path: Path) -> str:
    """Return the first sentence of a module's docstring (its first paragraph up to the first full stop)."""
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    paragraph = " ".join(doc.split("\n\n")[0].split())
    match = re.match(r"(.+?\.)(\s|$)", paragraph)
    return match.group(1) if match else paragraph


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def generated(name: str) -> str:
    """Return the text of one generated section."""
    return {"options": options_table, "layout": layout_table}[name]()


def update(text: str) -> str:
    """Return README text with every generated section (between its begin/end markers) rewritten."""
    for name in SECTIONS:
        begin, end = f"<!-- generated:{name} (python -m vascfem.app.docs) -->", f"<!-- end:{name} -->"
        pattern = re.compile(re.escape(begin) + ".*?" + re.escape(end), re.S)
        if not pattern.search(text):
            raise ValueError(f"README has no section markers {begin} ... {end}")
        text = pattern.sub(lambda m: f"{begin}\n{generated(name)}\n{end}", text)
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="rewrite (or --check) the README's generated sections")
    p.add_argument("--check", action="store_true", help="exit 1 when README.md is out of date")
    args = p.parse_args(argv)
    readme = ROOT / "README.md"
    text = readme.read_text()
    new = update(text)
    if args.check:
        print("README.md is up to date" if new == text else "README.md is out of date: run python -m vascfem.app.docs")
        return int(new != text)
    readme.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
