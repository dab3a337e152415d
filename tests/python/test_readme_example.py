"""The README's Python example, executed verbatim (in a folder where 00.mcap exists)."""
import os
import pathlib
import re

from conftest import ROOT, run

REAL = ROOT.parent / "shared" / "data" / "semantickitti-real"


def readme_python_example():
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_python_example_runs(tmp_path, capsys):
    run("ingest", "semantickitti", REAL, "--sequence", "00", "--frames", "0..3", "--allow-missing-labels",
        "-o", tmp_path / "00.mcap")
    code = readme_python_example()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        namespace = {}
        exec(compile(code, "README.md", "exec"), namespace)
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 3 and out[0].startswith("1317600000000000000 (124668, 3)")
    assert namespace["cd"] > 0
