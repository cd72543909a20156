"""The console scripts the set-up installs into .venv/bin, run as the README shows them.

``make test`` / ``make run`` install the package editable into ``.venv``, so setup.py's
console scripts are commands there. Each README line for them runs here word for word after
``. .venv/bin/activate``, in a scratch folder that links the repository's ``.venv`` and
``params`` (so ``fade.mcap`` lands there, not in the repository). Only the offline render gets
more words: the pillar scene with capped long steps (``--params params/pillar.yaml
--max-short-steps 100``), as the README's default flower takes about 30 s here.
"""
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from asagao_ros.recording import read_messages

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
VENV = REPO / '.venv'
SCRIPTS = ('asagao_sim', 'asagao_recorder', 'asagao_render')
START_TIMEOUT_S = 60.0      # a first start may compile the Numba kernels
EXIT_TIMEOUT_S = 20.0
RENDER_TIMEOUT_S = 180.0


def _readme_commands():
    """{script: [command line]} of the README's code lines that run one of SCRIPTS."""
    commands = {}
    for line in (REPO / 'README.md').read_text(encoding='utf-8').splitlines():
        if not line.startswith('    '):
            continue
        command = line.split('#', 1)[0].strip()
        word = command.split(' ', 1)[0]
        if word in SCRIPTS:
            commands.setdefault(word, []).append(command)
    return commands


def _readme_command(script):
    found = _readme_commands().get(script, [])
    assert len(found) == 1, f'the README should show one {script} line, found {found}'
    return found[0]


@pytest.fixture
def scratch(tmp_path):
    """A working folder as the README assumes it: .venv and params/ beside the user."""
    (tmp_path / '.venv').symlink_to(VENV)
    (tmp_path / 'params').symlink_to(REPO / 'params')
    return tmp_path


def _shell(command, cwd, env, **kwargs):
    # exec: the signals the test sends reach the command itself, not the shell.
    return subprocess.Popen(['bash', '-c', f'. .venv/bin/activate && exec {command}'],
                            cwd=cwd, env=env, **kwargs)


def test_the_set_up_installed_every_console_script_into_the_venv():
    from importlib.metadata import distribution
    declared = {e.name: e.value for e in distribution('asagao_ros').entry_points
                if e.group == 'console_scripts'}
    assert declared == {'asagao_sim': 'asagao_ros.simulator_node:main',
                        'asagao_recorder': 'asagao_ros.recorder_node:main',
                        'asagao_render': 'asagao_ros.render:main',
                        'asagao_foxglove': 'asagao_ros.foxglove_bridge:main'}
    for script in SCRIPTS:
        path = VENV / 'bin' / script
        assert path.is_file() and os.access(path, os.X_OK), f'{path} missing: run make venv'
        shebang = path.read_text(encoding='utf-8').splitlines()[0]
        assert Path(shebang[2:]).parent == VENV / 'bin', shebang
    # The editable install serves the working tree, not a copy.
    import asagao_ros
    assert Path(asagao_ros.__file__).resolve().parent == REPO / 'asagao_ros'


def test_asagao_render_help(scratch, ros_env):
    result = subprocess.run(['bash', '-c', '. .venv/bin/activate && asagao_render --help'],
                            cwd=scratch, env=ros_env, capture_output=True, text=True,
                            timeout=EXIT_TIMEOUT_S)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith('usage: asagao_render'), result.stdout
    assert '--output FILE.mcap' in result.stdout


def test_readme_render_line_renders_the_pillar(scratch, ros_env):
    command = _readme_command('asagao_render')
    assert command == 'asagao_render --output fade.mcap'
    proc = _shell(command + ' --params params/pillar.yaml --max-short-steps 100 --no-progress', scratch, ros_env,
                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=RENDER_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    frames = int(re.search(r'wrote fade\.mcap: (\d+) frames of the pillar', out).group(1))
    topics = [topic for topic, *_ in read_messages(scratch / 'fade.mcap')]
    assert topics.count('/asagao/flower') == frames >= 2
    assert topics.count('/parameter_events') == 1


def _wait_for_text(path, text, proc, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in path.read_text(errors='replace'):
            return
        assert proc.poll() is None, f'exited early ({proc.returncode}):\n{path.read_text()}'
        time.sleep(0.1)
    pytest.fail(f'timed out waiting for {text!r}:\n{path.read_text()}')


def test_readme_sim_and_recorder_lines_record_the_flower(scratch, ros_env):
    sim_line, recorder_line = _readme_command('asagao_sim'), _readme_command('asagao_recorder')
    logs = {'sim': scratch / 'sim.log', 'recorder': scratch / 'recorder.log'}
    procs = {}
    try:
        for name, line in (('recorder', recorder_line), ('sim', sim_line)):
            with open(logs[name], 'w') as log:
                procs[name] = _shell(line, scratch, ros_env, stdout=log, stderr=log)
        _wait_for_text(logs['recorder'], 'recording /asagao/flower', procs['recorder'],
                       START_TIMEOUT_S)
        time.sleep(2.0)                        # a few frames at 10 Hz
        for name in ('sim', 'recorder'):
            procs[name].send_signal(signal.SIGINT)
            assert procs[name].wait(timeout=EXIT_TIMEOUT_S) == 0, logs[name].read_text()
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert 'flower: 1050 nodes' in logs['sim'].read_text()   # params/flower.yaml was read
    topics = [topic for topic, *_ in read_messages(scratch / 'fade.mcap')]
    assert topics.count('/asagao/flower') >= 2 and '/diagnostics' in topics


def test_the_readme_shows_every_console_script():
    assert set(_readme_commands()) == set(SCRIPTS)
