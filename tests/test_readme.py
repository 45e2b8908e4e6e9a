"""The README's commands are what CI and users run: check they are there and agree with .ci/run."""
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_readme_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    blocks = [b.split("\n", 1)[1] for b in text.split("```")[1::2]]
    assert "./setup.sh && .venv/bin/slfcl demo" in blocks[0]
    assert blocks[1].strip() == "./setup.sh && .venv/bin/python -m pytest -q"


def test_ci_runs_the_readme_test_command():
    script = (ROOT / ".ci" / "run").read_text()
    awk = script.split("cmd=$(", 1)[1].split(" README.md)", 1)[0]
    out = subprocess.run(["bash", "-c", f"cd {ROOT} && {awk} README.md"], capture_output=True, text=True)
    assert out.stdout.strip() == "./setup.sh && .venv/bin/python -m pytest -q"


def test_readme_python_example_runs(runtime, tmp_path, monkeypatch):
    """The API example in the README is documentation that runs."""
    text = (ROOT / "README.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert (tmp_path / "scene.slfc").is_file()
    assert namespace["image"].shape == (90, 160, 3) and namespace["image"].max() > 0
    assert abs(len(namespace["cpca"]) / len(namespace["data"]) - 1) <= 0.02
