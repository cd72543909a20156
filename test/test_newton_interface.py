"""solver: newton (the default) through the interfaces a user touches: ``asagao_render
--params params/pillar.yaml`` writes an MCAP whose every published mesh, welded back from
its TRIANGLE_LIST, has no edge through a triangle (the exact audit), and the recorded
pillar curls down as it fades."""
import os
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker

from asagao_ros.core import audit

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRESET = os.path.join(REPO, 'params', 'pillar.yaml')


def _render(tmp_path, name, *extra):
    output = tmp_path / f'{name}.mcap'
    cmd = [sys.executable, '-m', 'asagao_ros.render', '--params', PRESET, '--output',
           str(output), '--start-time-ns', '0', '--no-progress', *extra]
    result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    meshes = []
    with open(output, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(topics=['/asagao/flower']):
            marker = deserialize_message(message.data, Marker)
            points = np.array([(p.x, p.y, p.z) for p in marker.points])
            meshes.append(audit.weld_points(points))
    return meshes


def _tip_reach_m(nodes):
    """How far the highest node stands above the base plane [m]: a curling pillar
    coils down."""
    return float(nodes[:, 2].max())


@pytest.fixture(scope='module')
def renders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('newton-render')
    return _render(tmp, 'pillar')


def test_every_published_mesh_of_the_rest_preset_is_free_of_self_intersection(renders):
    meshes = renders
    # The bloom, ten long steps of 0.5 h and the live frames between them (10 Hz of 5 h
    # in 60 s: 60 a long step).
    assert len(meshes) == 601
    for k, (nodes, triangles) in enumerate(meshes):
        pairs, _ = audit.self_intersections(nodes, triangles)
        assert pairs == 0, f'frame {k}: {pairs} edge-triangle crossings'


def test_the_recorded_pillar_curls_down_as_it_fades(renders):
    meshes = renders
    reach = [_tip_reach_m(nodes) for nodes, _ in meshes]
    assert reach[-1] < reach[0] - 5e-3, reach
