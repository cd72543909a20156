"""The ROS-native flow: `colcon build` installs a tree that `ros2 run` and ament can use.

The package is built once per module with the colcon next to the running interpreter,
from a copy of the working tree in a temporary folder (colcon crawls its base paths
recursively and would otherwise find the packages inside .venv; the copy also keeps
build/, install/, log/ and *.egg-info out of the repo).
"""
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'asagao_ros'
EXECUTABLES = ('asagao_sim', 'asagao_recorder', 'asagao_render', 'asagao_foxglove')
BUILD_TIMEOUT_S = 300
RUN_TIMEOUT_S = 60

# Never copied: top-level outputs of other builds, and caches anywhere in the tree.
_TOP_LEVEL_SKIP = {'.venv', '.git', 'build', 'install', 'log', 'recordings'}
_ANYWHERE_SKIP = shutil.ignore_patterns(
    '__pycache__', '*.pyc', '*.egg-info', '.pytest_cache', '.hypothesis', '.cache',
    '*.nbi', '*.nbc')


def _ignore(directory, names):
    skipped = set(_ANYWHERE_SKIP(directory, names))
    if Path(directory).resolve() == REPO:
        skipped |= _TOP_LEVEL_SKIP & set(names)
    return skipped


def _colcon():
    """The colcon next to this interpreter, else the one on PATH; never a skip."""
    beside = Path(sys.executable).parent / 'colcon'
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which('colcon')
    if found is None:
        pytest.fail(f'no colcon next to {sys.executable} nor on PATH')
    return found


def _env(**extra):
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.update(extra)
    return env


def _run(cmd, *, cwd, env, timeout):
    """Run cmd in its own process group; on timeout kill the whole group and fail."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f'{cmd[0]} timed out after {timeout} s:\n{out}')
    return proc.returncode, out


@pytest.fixture(scope='module')
def colcon_prefix(tmp_path_factory):
    """Build the working tree with colcon; return the package's install prefix."""
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'src' / PACKAGE
    shutil.copytree(REPO, src, ignore=_ignore, symlinks=True)
    colcon_home = tmp / 'colcon_home'  # no user defaults.yaml (e.g. symlink-install)
    colcon_home.mkdir()
    cmd = [_colcon(), '--log-base', str(tmp / 'log'), 'build',
           '--base-paths', str(tmp / 'src'),
           '--build-base', str(tmp / 'build'),
           '--install-base', str(tmp / 'install'),
           '--packages-select', PACKAGE,
           '--event-handlers', 'console_direct+']
    code, out = _run(cmd, cwd=tmp, env=_env(COLCON_HOME=str(colcon_home)),
                     timeout=BUILD_TIMEOUT_S)
    assert code == 0, f'colcon build failed ({code}):\n{out}'
    prefix = tmp / 'install' / PACKAGE  # colcon's default isolated layout
    assert prefix.is_dir(), f'no {prefix} after colcon build:\n{out}'
    return prefix


def _site_packages(prefix):
    found = sorted(prefix.glob('lib/python*/site-packages')) + sorted(
        prefix.glob('local/lib/python*/dist-packages'))
    assert len(found) == 1, f'expected one site-packages under {prefix}, got {found}'
    return found[0]


def _python_in_install_tree(prefix, tmp_path, code):
    """Run code with only the install tree on PYTHONPATH, from outside the repo."""
    env = _env(PYTHONPATH=str(_site_packages(prefix)), AMENT_PREFIX_PATH=str(prefix))
    return _run([sys.executable, '-c', code], cwd=tmp_path, env=env,
                timeout=RUN_TIMEOUT_S)


@pytest.mark.parametrize('name', EXECUTABLES)
def test_colcon_build_installs_executable_where_ros2_run_looks(colcon_prefix, name):
    script = colcon_prefix / 'lib' / PACKAGE / name
    assert script.is_file(), f'{script} missing (setup.cfg install_scripts?)'
    assert os.access(script, os.X_OK), f'{script} is not executable'
    first = script.read_text().splitlines()[0]
    assert first.startswith('#!'), f'{script} has no shebang: {first!r}'
    interpreter = first[2:].split()[0]
    assert Path(interpreter).exists(), f'{script} runs a missing {interpreter}'


def test_colcon_build_installs_package_xml_and_ament_index_marker(colcon_prefix):
    installed = colcon_prefix / 'share' / PACKAGE / 'package.xml'
    assert installed.read_bytes() == (REPO / 'package.xml').read_bytes()
    marker = colcon_prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'ament index marker {marker} missing'


def test_colcon_build_installs_every_params_yaml_of_the_repo(colcon_prefix):
    repo_params = sorted((REPO / 'params').glob('*.yaml'))
    assert repo_params, f'no params/*.yaml in {REPO}'
    share_params = colcon_prefix / 'share' / PACKAGE / 'params'
    for source in repo_params:
        installed = share_params / source.name
        assert installed.is_file(), f'{source.name} not installed to {share_params}'
        assert installed.read_bytes() == source.read_bytes(), f'{installed} differs'


def test_colcon_build_installs_every_msg_doc_of_the_repo(colcon_prefix):
    docs = sorted((REPO / 'msg_docs').glob('*.md')) + sorted(
        (REPO / 'msg_docs').glob('*.json'))
    share_docs = colcon_prefix / 'share' / PACKAGE / 'msg_docs'
    missing = [doc.name for doc in docs if not (share_docs / doc.name).is_file()]
    assert not missing, f'not installed to {share_docs}: {missing}'


def test_installed_core_imports_from_the_install_tree(colcon_prefix, tmp_path):
    code, out = _python_in_install_tree(
        colcon_prefix, tmp_path, 'import asagao_ros.core; print(asagao_ros.core.__file__)')
    assert code == 0, f'import asagao_ros.core failed from the install tree:\n{out}'
    imported = Path(out.strip().splitlines()[-1]).resolve()
    assert imported.is_relative_to(colcon_prefix.resolve()), (
        f'asagao_ros.core came from {imported}, not the install tree {colcon_prefix}')


def test_installed_entry_points_name_modules_in_the_install_tree(colcon_prefix, tmp_path):
    """What the ros2-run scripts load resolves to installed modules (found, not run)."""
    code, out = _python_in_install_tree(colcon_prefix, tmp_path, (
        'import importlib.metadata as md, importlib.util as iu\n'
        f'eps = md.distribution({PACKAGE!r}).entry_points\n'
        'for ep in eps.select(group="console_scripts"):\n'
        '    spec = iu.find_spec(ep.module)\n'
        '    print(ep.name, spec.origin if spec else None)\n'))
    assert code == 0, f'reading entry points from the install tree failed:\n{out}'
    origins = dict(line.split(' ', 1) for line in out.strip().splitlines())
    assert set(origins) == set(EXECUTABLES), f'console_scripts are {sorted(origins)}'
    for name, origin in origins.items():
        assert origin != 'None', f'module of {name} is not installed'
        assert Path(origin).resolve().is_relative_to(colcon_prefix.resolve()), (
            f'module of {name} came from {origin}, not the install tree')


def test_ament_index_finds_the_installed_share_directory(colcon_prefix, tmp_path):
    code, out = _python_in_install_tree(colcon_prefix, tmp_path, (
        'from ament_index_python.packages import get_package_share_directory\n'
        f'print(get_package_share_directory({PACKAGE!r}))\n'))
    assert code == 0, f'ament index lookup failed:\n{out}'
    found = Path(out.strip().splitlines()[-1]).resolve()
    assert found == (colcon_prefix / 'share' / PACKAGE).resolve()
