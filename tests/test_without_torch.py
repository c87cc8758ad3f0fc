"""What works without PyTorch (the optional extra): examples/train.py's help and its hint,
and the checkpoint's refusal. Each runs in a process where ``import torch`` fails, whether
or not torch is installed, so that these run (and can fail) on every install."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "train.py"
HIDE_TORCH = "import sys; sys.modules['torch'] = None; "  # import torch: ImportError
# run the script with torch unimportable, as on an install without the extra
WITHOUT_TORCH = HIDE_TORCH + (
    "sys.argv = sys.argv[1:]; import runpy; runpy.run_path(sys.argv[0], run_name='__main__')"
)


def run_without_torch(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", WITHOUT_TORCH, *args], capture_output=True, text=True, timeout=120
    )


def test_help_and_the_hint_work_without_torch(tmp_path):
    helped = run_without_torch(str(SCRIPT), "--help")
    assert helped.returncode == 0, helped.stderr
    assert "--workers" in helped.stdout and "gpnet-datagen[torch]" in helped.stdout
    refused = run_without_torch(str(SCRIPT), str(tmp_path / "none.zarr"))
    assert refused.returncode == 2
    assert "pip install 'gpnet-datagen[torch]'" in refused.stderr


def test_evaluate_policy_model_without_torch_says_what_to_install(tmp_path):
    """One line, exit status 2, before any trial."""
    checkpoint = tmp_path / "net.pt"
    checkpoint.write_bytes(b"whatever")
    argv = ["evaluate", "--policy", "model", "--checkpoint", str(checkpoint)]
    code = (
        HIDE_TORCH + f"from gpnet_datagen.datagen.cli import main; raise SystemExit(main({argv!r}))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"datagen: cannot use checkpoint {checkpoint}: --policy model needs PyTorch: "
        "pip install 'gpnet-datagen[torch]'"
    ]
