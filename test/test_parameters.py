"""The parameter table (ROS-free): it mirrors SimConfig, its ranges hold the defaults, its
validation names the range, and msg_docs lists exactly what the table says."""
import dataclasses
import os

import pytest

from asagao_ros.core import SimConfig
from asagao_ros.core import parameters as table

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MSG_DOCS = os.path.join(REPO, 'msg_docs', 'asagao_sim.md')


def test_every_simconfig_field_has_exactly_one_row():
    rows = [s.name for s in table.PARAMETERS if s.config]
    fields = [f.name for f in dataclasses.fields(SimConfig)]
    assert sorted(rows) == sorted(fields), (
        f'missing rows: {set(fields) - set(rows)}, rows without a field: '
        f'{set(rows) - set(fields)}')
    names = [s.name for s in table.PARAMETERS]
    assert len(names) == len(set(names))


def test_defaults_come_from_simconfig_and_are_allowed():
    cfg = SimConfig()
    for spec in table.PARAMETERS:
        if spec.config:
            assert spec.default == getattr(cfg, spec.name), spec.name
            assert type(spec.default) is type(getattr(cfg, spec.name)), spec.name
        assert table.check_value(spec, spec.default) is None, spec.name
    assert table.config_from_values(table.defaults()) == cfg
    table.check_config(table.config_from_values(table.defaults()))


def test_node_parameters_the_issue_names():
    for name in ('gamma_inner', 'gamma_outer', 'frame_id', 'publish_rate_hz',
                 'plant_hours_per_second', 'max_short_steps_per_frame', 'start_paused',
                 'scene', 'sections', 'tau_s'):
        assert name in table.PARAMETERS_BY_NAME
    spec = table.PARAMETERS_BY_NAME
    assert spec['frame_id'].default == 'asagao'
    assert spec['plant_hours_per_second'].default == pytest.approx(5 / 60)
    assert spec['gamma_inner'].range[:2] == (0.0, 0.95)
    assert spec['gamma_inner'].apply == table.LIVE
    assert spec['tau_s'].range[1] == table.TAU_LIMIT_S and spec['tau_s'].apply == table.RESET


@pytest.mark.parametrize('name', ['scene', 'sections', 'membrane_columns', 'pillar_count',
                                  'pillar_height_m', 'node_mass_kg', 'k_pillar_along'])
def test_structure_is_read_only(name):
    assert table.PARAMETERS_BY_NAME[name].read_only


def test_every_row_is_documented_and_typed():
    for spec in table.PARAMETERS:
        assert spec.type in (table.DOUBLE, table.INTEGER, table.BOOL, table.STRING,
                             table.DOUBLE_ARRAY)
        assert spec.apply in (table.STARTUP, table.RESET, table.LIVE)
        assert spec.doc and spec.doc[0].isupper(), spec.name
        if spec.type in (table.DOUBLE, table.INTEGER) and spec.name != 'marker_id':
            assert spec.range is not None, spec.name
        if spec.range is not None:
            low, high, step = spec.range
            assert low < high
            if spec.type == table.INTEGER:
                assert all(isinstance(v, int) for v in spec.range), spec.name
        # Units written the table's way (SI names end in their unit).
        for suffix, unit in (('_m', 'm'), ('_s', 's'), ('_h', 'h'), ('_kg', 'kg'),
                             ('_hz', 'Hz')):
            if spec.name.endswith(suffix):
                assert spec.unit == unit, spec.name
        assert spec.unit in spec.description() or not spec.unit


def test_check_value_names_the_range():
    gamma = table.PARAMETERS_BY_NAME['gamma_inner']
    assert table.check_value(gamma, 0.5) is None
    reason = table.check_value(gamma, 1.5)
    assert '[0, 0.95]' in reason and '1.5' in reason
    assert 'finite' in table.check_value(gamma, float('nan'))
    rate = table.PARAMETERS_BY_NAME['publish_rate_hz']
    assert 'Hz' in table.check_value(rate, 0.0)
    scene = table.PARAMETERS_BY_NAME['scene']
    assert 'pillar, flower' in table.check_value(scene, 'garden')
    position = table.PARAMETERS_BY_NAME['position_m']
    assert table.check_value(position, [0.0, 1.0, 2.0]) is None
    assert table.check_value(position, [0.0, 1.0]) is not None
    assert table.check_value(table.PARAMETERS_BY_NAME['frame_id'], '') is not None
    assert table.check_value(table.PARAMETERS_BY_NAME['sections'], 2.5) is not None


def test_msg_docs_lists_exactly_the_table():
    with open(MSG_DOCS, encoding='utf-8') as f:
        text = f.read()
    assert table.msg_docs_section(text) == table.markdown_parameters(), (
        'msg_docs/asagao_sim.md disagrees with the parameter table; run '
        '`python -m asagao_ros.core.parameters msg_docs/asagao_sim.md`')
    lines = table.msg_docs_section(text).splitlines()
    assert len(lines) == len(table.PARAMETERS)
    for spec, line in zip(table.PARAMETERS, lines):
        assert line.startswith(f'* **{spec.name}** ({spec.type}, ')


def test_msg_docs_names_the_interface():
    with open(MSG_DOCS, encoding='utf-8') as f:
        text = f.read()
    for heading in ('## Published Topics', '## Services', '## Parameters'):
        assert heading in text
    for item in ('**~/flower**', '**/diagnostics**', '**~/reset**', '**~/pause**',
                 '**~/step**', 'REP 103'):
        assert item in text


def test_descriptors_carry_ranges_and_read_only():
    # Building descriptors needs rcl_interfaces only, no running ROS.
    from rcl_interfaces.msg import ParameterType
    from asagao_ros.simulator_node import parameter_descriptor
    gamma = parameter_descriptor(table.PARAMETERS_BY_NAME['gamma_inner'])
    assert gamma.type == ParameterType.PARAMETER_DOUBLE and not gamma.read_only
    assert gamma.floating_point_range[0].from_value == 0.0
    assert gamma.floating_point_range[0].to_value == 0.95
    sections = parameter_descriptor(table.PARAMETERS_BY_NAME['sections'])
    assert sections.read_only and sections.integer_range[0].step == 1
    tau = parameter_descriptor(table.PARAMETERS_BY_NAME['tau_s'])
    assert 'Unit: s.' in tau.description and 'on ~/reset' in tau.description


def test_each_config_part_takes_effect_as_its_rows_say():
    """What is fixed at start (the scene) is never changed live; what a user steers (the
    gammas) always is; every field is in exactly one part."""
    from asagao_ros.core.scene.config import CONFIG_PARTS, PART_OF
    assert set(PART_OF) == set(table.CONFIG_FIELDS)
    assert sum(len(dataclasses.fields(cls)) for cls in CONFIG_PARTS.values()) == len(PART_OF)
    for spec in table.CONFIG_SPECS:
        if spec.part == 'scene_config':
            assert spec.apply in (table.STARTUP, table.RESET), spec.name
        if spec.part == 'control':
            assert spec.apply == table.LIVE, spec.name


def test_the_solver_table_has_every_choice_of_the_solver_row():
    from asagao_ros.core.simulation import SOLVER_STEPS
    assert set(SOLVER_STEPS) == set(table.PARAMETERS_BY_NAME['solver'].choices)


def test_check_config_names_the_range_from_the_table():
    cfg = table.config_from_values(table.defaults())
    with pytest.raises(ValueError, match=r'gamma_outer must be in \[0, 0\.95\], got 1'):
        table.check_config(cfg.replace(gamma_outer=1.0))
    with pytest.raises(ValueError, match='solver must be one of dynamics, newton'):
        table.check_config(cfg.replace(solver='lbfgs'))
    with pytest.raises(ValueError, match='contact_offset_m must be >= 0 and below'):
        table.check_config(cfg.replace(contact_offset_m=0.002))
