"""Path integration knows nothing of the stages after it: no module of ``mpjax.pi``
imports the predictive-coding model (``mpjax.pc``), at module level or inside a
function. The ``mpjax pi`` parsers (sweep spec included) load no module of the model
or of the compiled sweep."""

import ast
import subprocess
import sys
from pathlib import Path

import mpjax.pi


def test_path_integration_imports_no_predictive_coding():
    root = Path(mpjax.pi.__file__).parent
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
                if node.module == "mpjax":
                    names = [f"mpjax.{alias.name}" for alias in node.names]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                assert not (name == "mpjax.pc" or name.startswith("mpjax.pc.")), (
                    f"{path.relative_to(root)} imports {name}"
                )


def test_the_parsers_load_no_model_or_sweep_program():
    code = (
        "import sys, mpjax.pi.cli, mpjax.pi.sweep.spec; "
        "print(sorted(m for m in sys.modules if m.startswith('mpjax.pi')))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    loaded = set(ast.literal_eval(done.stdout))
    assert loaded == {
        "mpjax.pi",
        "mpjax.pi.choices",
        "mpjax.pi.cli",
        "mpjax.pi.sweep",
        "mpjax.pi.sweep.cli",
        "mpjax.pi.sweep.spec",
    }
