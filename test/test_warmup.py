"""The set-up's warm-up (asagao_ros.core.warmup): what it reads and which paths it runs.

Whether it leaves nothing to compile for a first start is measured where a fresh cache
can be afforded: ``python bench/startup.py`` (the "after set-up" case counts the kernels
compiled at that start).
"""
from pathlib import Path

import yaml

from asagao_ros.core import SimConfig, warmup
from asagao_ros.core.newton import solver as newton
from asagao_ros.core.simulation import Simulation

REPO = Path(__file__).resolve().parents[1]


def test_params_files_become_the_configs_the_node_would_run():
    fields = set(SimConfig.__dataclass_fields__)
    for path in sorted((REPO / 'params').glob('*.yaml')):
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
        shared = doc.get('/**', {}).get('ros__parameters', {})
        # One config per node section (a garden's flowers), else one for '/**'.
        own = [body['ros__parameters'] for node, body in doc.items() if node != '/**']
        configs = warmup.config_from_params_file(path)
        assert len(configs) == max(1, len(own)), path.name
        for cfg, values in zip(configs, own or [{}]):
            expected = {**shared, **values}
            for name in fields & set(expected):
                assert getattr(cfg, name) == expected[name], (path.name, name)
            for name in fields - set(expected):
                assert getattr(cfg, name) == getattr(SimConfig(), name), (path.name, name)
    garden = warmup.config_from_params_file(REPO / 'params' / 'garden.yaml')
    assert [(c.scene, c.gamma_inner, c.gamma_outer) for c in garden] == [
        ('flower', 0.7, 0.05), ('flower', 0.5, 0.05), ('flower', 0.3, 0.05)]


def test_the_sparse_newton_branch_is_taken_while_forced_and_only_then(monkeypatch):
    calls = []
    real = newton._block_triplets
    monkeypatch.setattr(newton, '_block_triplets', lambda *args: calls.append(1) or real(*args))
    cfg = SimConfig(solver='newton', **warmup.TINY_SCENES[0])
    sim = Simulation(cfg)
    sim.long_step(max_short_steps=3)
    assert not calls                      # a tiny scene is always factored in its band
    before = newton.BAND_WIDEN_MAX_DOF
    with warmup._sparse_newton(cfg) as forced:
        report = forced.long_step(max_short_steps=3)
    assert calls and report.short_steps >= 1
    assert newton.BAND_WIDEN_MAX_DOF == before
    calls.clear()
    sim.long_step(max_short_steps=3)
    assert not calls                      # restored
