"""python/README.md's Python examples, run in order as a user would run them, from the
repository's root, so that they cannot go stale. A block whose first line is
``# requires: X`` is skipped, with the reason, where the module or file X is absent."""

import importlib.util
import os
import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
README = ROOT / "python" / "README.md"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def blocks():
    return BLOCK.findall(README.read_text(encoding="utf-8"))


def missing(code):
    first = code.splitlines()[0]
    m = re.match(r"#\s*requires:\s*(\S+)", first)
    if not m:
        return None
    need = m[1]
    if "/" in need or need.endswith(".safetensors"):
        return None if (ROOT / need).exists() else f"{need} is absent"
    return None if importlib.util.find_spec(need) else f"{need} is not installed"


@pytest.fixture(scope="module")
def exported():
    """The export the README's shell block writes, where the export binary is built."""
    binary = ROOT / "target" / "release" / "export"
    out = ROOT / "runs" / "deep50-paper.safetensors"
    if binary.exists() and not out.exists():
        out.parent.mkdir(exist_ok=True)
        subprocess.run([str(binary), "--model", "models/reference/deep50-paper/best.bpk",
                        "--out", str(out)], cwd=ROOT, check=True, capture_output=True)
    return out


def test_the_readme_has_its_examples():
    codes = blocks()
    assert len(codes) >= 4, "python/README.md lost its examples"
    assert any("stable_baselines3" in c for c in codes)
    assert any("evaluate" in c for c in codes)


@pytest.mark.parametrize("index", range(len(blocks())))
def test_a_readme_example_runs(index, exported, monkeypatch, capsys):
    code = blocks()[index]
    reason = missing(code)
    if reason:
        pytest.skip(f"python/README.md example {index + 1}: {reason}")
    monkeypatch.chdir(ROOT)
    exec(compile(code, f"python/README.md example {index + 1}", "exec"), {"__name__": "__readme__"})
