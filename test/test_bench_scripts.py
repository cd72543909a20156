"""Every benchmark in bench/ still parses and starts: ``--help`` imports it whole and
builds its argument parser (the benchmarks themselves are too slow for the suite), and
no name in it is used without being bound."""
import ast
import builtins
import glob
import os
import subprocess
import sys

import pytest

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# bench/_common.py is the benches' shared set-up, not a benchmark.
SCRIPTS = sorted(p for p in glob.glob(os.path.join(REPO, 'bench', '*.py'))
                 if not os.path.basename(p).startswith('_'))


def test_there_are_benchmarks():
    assert {'tradeoff.py', 'reference.py', 'live.py', 'peers.py', 'sweep_scaling.py'} <= \
        {os.path.basename(p) for p in SCRIPTS}


MODULE_NAMES = {'__file__', '__name__', '__doc__', '__spec__', '__package__', '__path__',
                '__builtins__', '__loader__'}


def unbound_names(source):
    """The names ``source`` reads that nothing in it binds (no import, assignment,
    definition, argument, except or match capture) and that are not builtins: a
    forgotten import, which --help does not reach when it sits in a function body."""
    tree = ast.parse(source)
    bound = set(dir(builtins)) | MODULE_NAMES
    read = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            if isinstance(node.ctx, ast.Load):
                read.setdefault(node.id, node.lineno)
            else:
                bound.add(node.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            bound.update((a.asname or a.name).split('.')[0] for a in node.names)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            bound.add(node.name)
        elif isinstance(node, ast.arg):
            bound.add(node.arg)
        elif isinstance(node, ast.ExceptHandler) and node.name:
            bound.add(node.name)
        elif isinstance(node, (ast.MatchAs, ast.MatchStar)) and node.name:
            bound.add(node.name)
        elif isinstance(node, ast.MatchMapping) and node.rest:
            bound.add(node.rest)
    return {name: line for name, line in read.items() if name not in bound}


def test_the_unbound_name_check_finds_a_forgotten_import():
    assert unbound_names('import os\ndef f():\n    return os.sep, _common.x\n') == \
        {'_common': 3}
    assert unbound_names('def f(a, *b, **c):\n    return [a for a in b], c, len\n') == {}


SOURCES = sorted(glob.glob(os.path.join(REPO, 'bench', '*.py'))
                 + glob.glob(os.path.join(REPO, 'test', '*.py'))
                 + glob.glob(os.path.join(REPO, 'asagao_ros', '**', '*.py'), recursive=True))


@pytest.mark.parametrize('path', SOURCES, ids=lambda p: os.path.relpath(p, REPO))
def test_every_name_a_module_reads_is_bound(path):
    with open(path, encoding='utf-8') as f:
        assert unbound_names(f.read()) == {}


@pytest.mark.parametrize('script', SCRIPTS, ids=os.path.basename)
def test_benchmark_imports_and_prints_its_usage(script, ros_env):
    result = subprocess.run([sys.executable, script, '--help'], cwd=REPO, env=ros_env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout.lower(), result.stdout


def _bench_module(name):
    import importlib
    bench = os.path.join(REPO, 'bench')
    if bench not in sys.path:
        sys.path.insert(0, bench)
    return importlib.import_module(name)


def test_quick_results_go_to_the_scratch_folder_full_ones_to_msg_docs():
    common = _bench_module('_common')
    quick = common.output_path('img/tradeoff.png', quick=True)
    assert quick == os.path.join(REPO, 'build', 'bench-quick', 'img', 'tradeoff.png')
    assert common.output_path('tradeoff.md', quick=True, write=True) == \
        os.path.join(REPO, 'msg_docs', 'tradeoff.md')
    assert common.output_path('tradeoff.md', quick=False) == \
        os.path.join(REPO, 'msg_docs', 'tradeoff.md')


def test_tradeoff_quick_never_writes_msg_docs_unless_asked(monkeypatch, tmp_path):
    """bench/tradeoff.py --quick end to end on one cheap setting (the pillar's rest state
    to 1.5 h, compared with itself as the reference): the table and the plot land in the
    scratch folder, and in msg_docs only with --write."""
    common = _bench_module('_common')
    tradeoff = _bench_module('tradeoff')
    from asagao_ros import sweep
    monkeypatch.setattr(common, 'MSG_DOCS', str(tmp_path / 'msg_docs'))
    monkeypatch.setattr(common, 'SCRATCH', str(tmp_path / 'scratch'))
    setting = tradeoff.Setting('pillar', 'newton', 'solver', dict(solver='newton'))
    monkeypatch.setattr(tradeoff, 'settings', lambda quick: [setting])

    def own_fade_as_reference(configs, *, end_h, executor=None, **options):
        tasks = [tradeoff.setting_task(setting, e, 1) for e in end_h]
        results, _ = sweep.run(tasks, executor=executor, cache_dir=str(tmp_path / 'cache'),
                               progress=False)
        return [tradeoff.reference._as_reference(r) for r in results]

    monkeypatch.setattr(tradeoff.reference, 'load_or_compute_many', own_fade_as_reference)
    argv = ['--quick', '--scenes', 'pillar', '--repeats', '1', '--workers', '1',
            '--cache-dir', str(tmp_path / 'cache'), '--no-progress']
    tradeoff.main(argv)
    table = (tmp_path / 'scratch' / 'tradeoff.md').read_text()
    assert '| newton | newton |' in table and '| 0 | 0 |' in table   # RMS and max 0 mm
    assert (tmp_path / 'scratch' / 'img' / 'tradeoff.png').exists()
    assert not (tmp_path / 'msg_docs').exists()
    tradeoff.main(argv + ['--write'])
    assert (tmp_path / 'msg_docs' / 'tradeoff.md').exists()
    assert (tmp_path / 'msg_docs' / 'img' / 'tradeoff.png').exists()


def test_fade_reports_each_pillars_curl_beside_the_audit_counts(ros_env):
    """bench/fade.py --json on the flower's first long step: every entry carries the five
    pillars' curls (their mean is the tip curl; all 0 at the bloom), and the audit's
    counts of crossings and inverted cells are 0; the table prints the curls' range."""
    import json
    args = [sys.executable, os.path.join('bench', 'fade.py'), '--scene', 'flower',
            '--end-hours', '0.5']
    result = subprocess.run(args + ['--json'], cwd=REPO, env=ros_env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    steps = json.loads(result.stdout)['long_steps']
    assert [s['hours'] for s in steps] == [0.0, 0.5]
    for s in steps:
        assert len(s['pillar_curls_deg']) == 5
        assert abs(sum(s['pillar_curls_deg']) / 5 - s['tip_curl_deg']) < 1e-9
        assert s['self_intersections'] == 0 and s['inverted_cells'] == 0
    assert all(abs(c) < 1e-9 for c in steps[0]['pillar_curls_deg'])
    assert min(steps[1]['pillar_curls_deg']) > 90.0     # every petal has curled inward
    table = subprocess.run(args, cwd=REPO, env=ros_env, capture_output=True, text=True,
                           timeout=600)
    assert table.returncode == 0, table.stderr
    low, high = min(steps[1]['pillar_curls_deg']), max(steps[1]['pillar_curls_deg'])
    assert f'{low:.1f}..{high:.1f}' in table.stdout


def test_performance_quick_writes_its_page_to_the_scratch_folder(monkeypatch, tmp_path,
                                                                 ros_env):
    """bench/performance.py --quick end to end (the cheap presets' fades, a short step,
    steering, the Marker encoding; a minute or two): the page lands in the scratch folder,
    names the CPU, has every section and no date, and --render-only writes it again from
    the saved JSON; msg_docs is not touched."""
    import re
    common = _bench_module('_common')
    performance = _bench_module('performance')
    for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID'):
        monkeypatch.setenv(key, ros_env[key])
    monkeypatch.setattr(common, 'MSG_DOCS', str(tmp_path / 'msg_docs'))
    monkeypatch.setattr(common, 'SCRATCH', str(tmp_path / 'scratch'))
    assert performance.main(['--quick']) == 0
    page = (tmp_path / 'scratch' / 'performance.md').read_text()
    for heading in ('## A fade per preset', '## Start-up', "## One short step of the paper's",
                    '## Steering', '## A Marker to the wire'):
        assert heading in page
    assert common.cpu_name() in page
    for preset in performance.QUICK_PRESETS:
        assert f'| `{preset}.yaml` |' in page
    assert '| `pillar.yaml` | pillar | newton, 1e-7 N |' in page
    assert not re.search(r'\b20\d\d-\d\d-\d\d\b', page)
    assert not (tmp_path / 'msg_docs').exists()
    (tmp_path / 'scratch' / 'performance.md').unlink()
    assert performance.main(['--quick', '--render-only']) == 0
    assert (tmp_path / 'scratch' / 'performance.md').read_text() == page
