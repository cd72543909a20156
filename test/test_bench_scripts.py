"""Every benchmark in bench/ still parses and starts: ``--help`` imports it whole and
builds its argument parser (the benchmarks themselves are too slow for the suite)."""
import glob
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = sorted(glob.glob(os.path.join(REPO, 'bench', '*.py')))


def test_there_are_benchmarks():
    assert {'tradeoff.py', 'reference.py', 'live.py', 'peers.py'} <= \
        {os.path.basename(p) for p in SCRIPTS}


@pytest.mark.parametrize('script', SCRIPTS, ids=os.path.basename)
def test_benchmark_imports_and_prints_its_usage(script, ros_env):
    result = subprocess.run([sys.executable, script, '--help'], cwd=REPO, env=ros_env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout.lower(), result.stdout
