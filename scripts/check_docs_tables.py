#!/usr/bin/env python3
"""No measurement lost: every Markdown table row of the README at a reference commit (default
306886d, before the README was split into docs/) must appear in README.md or docs/*.md.

Rows are compared after normalising whitespace (runs of spaces collapsed, cells trimmed).
Prints the found and missing counts, and each missing row; exits 1 when any is missing.

    python3 scripts/check_docs_tables.py [COMMIT]
"""
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
REFERENCE = "306886d"


def table_rows(text):
    """Every table line (starts and ends with '|'), separator lines included, normalised."""
    rows = []
    for line in text.splitlines():
        s = line.strip()
        if len(s) > 1 and s.startswith("|") and s.endswith("|"):
            cells = [re.sub(r"\s+", " ", c).strip() for c in s[1:-1].split("|")]
            rows.append("| " + " | ".join(cells) + " |")
    return rows


def current_rows():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    return {row for f in files for row in table_rows(f.read_text())}


def check(commit=REFERENCE):
    old = subprocess.run(["git", "show", f"{commit}:README.md"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    have = current_rows()
    rows = [r for r in table_rows(old) if not re.fullmatch(r"\|( ?-+:? ?\|| ?:?-+:? ?\|)+", r)]
    missing = [r for r in rows if r not in have]
    return len(rows) - len(missing), missing


def main():
    commit = sys.argv[1] if len(sys.argv) > 1 else REFERENCE
    found, missing = check(commit)
    print(f"table rows of {commit}:README.md: {found} found, {len(missing)} missing")
    for row in missing:
        print(f"missing: {row}")
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
