"""The run layer sits below training and evaluation (issue 20, item 3): loading a run, its
config and its checkpoint, and evaluating it import no training code."""

import subprocess
import sys

LOWER = ("l2world.runs", "l2world.run_config", "l2world.eval.evaluate")


def test_run_layer_and_evaluation_import_no_training_code():
    # one fresh interpreter: none of the three (nor what they import) loads l2world.train
    code = (f"import sys, {', '.join(LOWER)}\n"
            "print(sorted(m for m in sys.modules if m.startswith('l2world.train')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", f"{LOWER} import {out.stdout.strip()}"
