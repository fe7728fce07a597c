"""The README's usage section runs as written: every command line of its first ``bash`` block, in
order (later lines read what earlier ones wrote), in a temporary copy of the repository's data,
each exiting 0.  None is skipped; the quick start's install commands are not part of it (CI runs
the test command itself, .ci/run)."""
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("readme")]


def usage_lines() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Using it"):]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    return [line.strip() for line in block.splitlines() if line.strip() and not line.strip().startswith("#")]


def test_the_usage_section_is_what_the_test_runs():
    lines = usage_lines()
    assert len(lines) >= 12 and all(line.startswith("brdf-fit ") for line in lines)


def test_every_usage_line_runs_as_written(tmp_path, monkeypatch, capsys):
    """The first line runs as a real process through the installed ``brdf-fit`` script (the entry
    point, the shell); the others through the same ``main`` in this process, so the fits share
    their compiled solvers instead of compiling them once per line."""
    from fitter.cli import main

    shutil.copytree(ROOT / "data", tmp_path / "data")
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    env = {**os.environ, "PATH": str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"],
           "COLUMNS": "80"}
    first, *rest = usage_lines()
    r = subprocess.run(["bash", "-c", first], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "Traceback" not in r.stderr, f"{first}\n{r.stderr[-2000:]}"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "80")
    for line in rest:
        words = shlex.split(line, comments=True)
        assert words[0] == "brdf-fit", line
        try:
            main(words[1:])
            code = 0
        except SystemExit as e:
            code = e.code or 0
        captured = capsys.readouterr()
        assert code == 0, f"{line}\n{captured.err[-2000:]}"
        assert "Traceback" not in captured.err, line
    assert (tmp_path / "fits" / "gold-ggx.fit.json").exists() and (tmp_path / "presets").is_dir()
    assert list((tmp_path / "fits").glob("red-plastic.corner.png"))


def test_the_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """The usage section's Python block, executed as it stands, in a copy of the data."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Using it"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    shutil.copytree(ROOT / "data", tmp_path / "data")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert "[[Fit Statistics]]" in capsys.readouterr().out  # the report was printed
    rho, m = scope["rho"], scope["m"]
    assert rho.shape == (5, 3) and (rho > 0).all()
    assert abs(rho / m.values[:5] - 1).max() < 0.2  # gold fitted by its own family: close to its data
    assert set(scope["figures"]) == {"polar", "halfdiff", "residuals"}
