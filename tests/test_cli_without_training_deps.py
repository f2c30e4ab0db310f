"""The robot's command line works on a computer without the training dependencies."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BLOCK = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'sklearn', 'skl2onnx', 'onnx', 'pybullet', 'skimage', 'matplotlib', 'mcap'}:
            raise ImportError(f'{name} is not installed on this robot')
sys.meta_path.insert(0, _Block())
"""


def test_cli_builds_and_runs_help_without_sklearn_or_pybullet():
    code = BLOCK + "from robot.cli import main\nimport sys\nsys.exit(main(['run', '--help']))"
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "--camera" in r.stdout and "--link" in r.stdout


def test_cli_choices_match_the_training_module():
    from models import train
    from models.tools import cli

    assert cli.CLASSIFIERS == train.CLASSIFIERS
    assert cli.SCALERS == train.SCALERS
