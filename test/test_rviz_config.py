"""``config/vo.rviz`` shows vo_node's default topics and frames, and is installed."""

import ast
import os
import runpy

import setuptools
import yaml

from tcsfm_ros.ros.params import NodeParameters

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RVIZ = os.path.join(REPO_ROOT, 'config', 'vo.rviz')
VO_NODE = os.path.join(REPO_ROOT, 'tcsfm_ros', 'ros', 'vo_node.py')
# The node's subscriptions are in vo_node.py, its per-frame publishers beside it.
NODE_SOURCES = (VO_NODE, os.path.join(REPO_ROOT, 'tcsfm_ros', 'ros', 'publishing.py'))


def node_topics():
    """Return ``{(message type, topic)}`` of vo_node's publishers and subscriptions (source)."""
    trees = []
    for path in NODE_SOURCES:
        with open(path, encoding='utf-8') as source:
            trees.append(ast.parse(source.read()))
    found = set()
    for node in (node for tree in trees for node in ast.walk(tree)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                node.func.attr in ('create_publisher', 'create_subscription'):
            kind, topic = node.args[0], node.args[1]
            assert isinstance(kind, ast.Name) and isinstance(topic, ast.Constant)
            found.add((kind.id, topic.value))
    return found


def displays():
    """Return the parsed file and every display in it, groups flattened."""
    with open(RVIZ, encoding='utf-8') as handle:
        config = yaml.safe_load(handle)
    pending, flat = list(config['Visualization Manager']['Displays']), []
    while pending:
        display = pending.pop(0)
        pending += display.get('Displays', [])
        flat.append(display)
    return config, flat


def test_the_displays_use_the_node_default_topics():
    topics = node_topics()
    assert ('Odometry', 'odom') in topics and ('Image', 'depth/image') in topics
    config, flat = displays()
    by_class = {}
    for display in flat:
        by_class.setdefault(display['Class'], []).append(display)
    assert set(by_class) <= {'rviz_default_plugins/' + name for name in
                             ('Grid', 'Image', 'Odometry', 'Path', 'TF')}

    def shown(cls):
        return {d['Topic']['Value'] for d in by_class[cls] if d.get('Enabled', True)}
    # The camera input and the depth output: every Image topic of the node, default names.
    assert shown('rviz_default_plugins/Image') == {'/' + t for k, t in topics if k == 'Image'}
    assert shown('rviz_default_plugins/Odometry') == {'/' + t for k, t in topics
                                                      if k == 'Odometry'}
    assert shown('rviz_default_plugins/Path') == {'/' + t for k, t in topics if k == 'Path'}
    assert by_class['rviz_default_plugins/TF'][0]['Enabled']
    parameters = NodeParameters()
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == parameters.odom_frame
    assert manager['Views']['Current']['Target Frame'] == parameters.base_frame
    # The depth image is metres: a fixed range, not normalised per frame.
    depth = [d for d in by_class['rviz_default_plugins/Image']
             if d['Topic']['Value'] == '/depth/image'][0]
    assert depth['Normalize Range'] is False and depth['Max Value'] > depth['Min Value']


def test_setup_installs_the_rviz_config(monkeypatch):
    captured = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kwargs: captured.update(kwargs))
    monkeypatch.chdir(REPO_ROOT)
    runpy.run_path(os.path.join(REPO_ROOT, 'setup.py'))
    installed = dict(captured['data_files'])
    assert 'config/vo.rviz' in installed['share/tcsfm_ros/config']
