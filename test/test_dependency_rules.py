"""The core is ROS-free and depends on no other part of the package."""

import ast
import os

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORE_DIR = os.path.join(REPO_ROOT, 'tcsfm_ros', 'core')

# Top-level modules that core must never import.
FORBIDDEN_MODULES = {'rclpy', 'rosbags', 'tf2_ros', 'launch', 'cv_bridge'}
# Sub-packages of tcsfm_ros that depend on core and so must not be imported by it.
FORBIDDEN_SUBPACKAGES = {'ros', 'cli', 'training', 'evaluation', 'data', 'camera', 'bench',
                         'experiments', 'demo', 'replay', 'pipeline'}


def _is_forbidden(module):
    parts = module.split('.')
    if parts[0] in FORBIDDEN_MODULES or parts[0].endswith('_msgs'):
        return True
    return parts[0] == 'tcsfm_ros' and len(parts) > 1 and parts[1] in FORBIDDEN_SUBPACKAGES


def _resolve_relative(path, level, module):
    """Turn a relative import in ``path`` into an absolute dotted name."""
    package = os.path.relpath(os.path.dirname(path), REPO_ROOT).split(os.sep)
    if level > 1:
        package = package[:-(level - 1)]
    return '.'.join(package + ([module] if module else []))


def imported_modules(path):
    """Yield ``(line, module)`` for every import statement in the file at ``path``."""
    with open(path, encoding='utf-8') as source:
        tree = ast.parse(source.read(), filename=path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _resolve_relative(path, node.level, node.module)
            else:
                base = node.module
            yield node.lineno, base
            # 'from tcsfm_ros import ros' imports a sub-package by name.
            for alias in node.names:
                yield node.lineno, base + '.' + alias.name


def core_sources():
    for dirpath, dirnames, filenames in os.walk(CORE_DIR):
        dirnames[:] = sorted(d for d in dirnames if d != '__pycache__')
        for filename in sorted(filenames):
            if filename.endswith('.py'):
                yield os.path.join(dirpath, filename)


def test_rule_catches_forbidden_imports(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text('import os\nfrom sensor_msgs.msg import Image\nimport rclpy.node\n'
                   'from tcsfm_ros import ros\nfrom tcsfm_ros.data.kitti import Kitti\n')
    lines = {line for line, module in imported_modules(str(bad)) if _is_forbidden(module)}
    assert sorted(lines) == [2, 3, 4, 5]


def test_core_imports_no_ros_and_no_dependent_subpackage():
    sources = list(core_sources())
    assert sources, 'no Python files found under tcsfm_ros/core'
    offences = []
    for path in sources:
        seen = set()
        for line, module in imported_modules(path):
            if _is_forbidden(module) and line not in seen:
                seen.add(line)
                offences.append('%s:%d imports %s'
                                % (os.path.relpath(path, REPO_ROOT), line, module))
    assert not offences, 'tcsfm_ros/core must stay ROS-free:\n' + '\n'.join(offences)


PACKAGE_DIR = os.path.join(REPO_ROOT, 'tcsfm_ros')
ROS_DIR = os.path.join(PACKAGE_DIR, 'ros')
# The ROS runtime: only tcsfm_ros/ros may import it. (``rosbags``, the pure-Python bag
# format library that data/ reads and writes bags with, is not ROS and is allowed; message
# *types* of rosbags' own typestore are plain classes.)
ROS_RUNTIME = {'rclpy', 'tf2_ros', 'tf2_py', 'launch', 'launch_ros', 'cv_bridge',
               'builtin_interfaces', 'rosidl_runtime_py', 'message_filters', 'rosbag2_py'}


def _is_ros_runtime(module):
    top = module.split('.')[0]
    return top in ROS_RUNTIME or top.endswith('_msgs') or top.endswith('_srvs')


def package_sources(folder=PACKAGE_DIR):
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if d != '__pycache__')
        for filename in sorted(filenames):
            if filename.endswith('.py'):
                yield os.path.join(dirpath, filename)


def _offences(paths, forbidden):
    out = []
    for path in paths:
        seen = set()
        for line, module in imported_modules(path):
            if forbidden(module) and line not in seen:
                seen.add(line)
                out.append('%s:%d imports %s' % (os.path.relpath(path, REPO_ROOT), line, module))
    return out


def test_ros_rule_catches_runtime_and_message_imports(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text('import rclpy\nfrom std_srvs.srv import Trigger\nimport numpy\n'
                   'from rosbags.highlevel import AnyReader\n'
                   'def f():\n    from nav_msgs.msg import Odometry\n')
    assert [line for line, module in imported_modules(str(bad))
            if _is_ros_runtime(module)] == [1, 2, 2, 6, 6]


def test_only_the_ros_package_imports_rclpy_and_messages():
    sources = [path for path in package_sources()
               if not path.startswith(ROS_DIR + os.sep)]
    assert sources
    offences = _offences(sources, _is_ros_runtime)
    assert not offences, ('only tcsfm_ros/ros may import rclpy and message packages (move the '
                          'ROS part there):\n' + '\n'.join(offences))


def _layer_sources(name):
    """Return the sources of ``tcsfm_ros/<name>.py`` or of the package ``tcsfm_ros/<name>/``."""
    module = os.path.join(PACKAGE_DIR, name + '.py')
    folder = os.path.join(PACKAGE_DIR, name)
    sources = ([module] if os.path.isfile(module) else []) + (
        list(package_sources(folder)) if os.path.isdir(folder) else [])
    assert sources, f'tcsfm_ros/{name} not found'
    return sources


def _imports_subpackage(*names):
    def forbidden(module):
        parts = module.split('.')
        return parts[0] == 'tcsfm_ros' and len(parts) > 1 and parts[1] in names
    return forbidden


def test_replay_does_not_import_training():
    offences = _offences(_layer_sources('replay'), _imports_subpackage('training'))
    assert not offences, ("replay runs the node's pipeline; configs come from core.config, "
                          'not training/:\n' + '\n'.join(offences))


def test_evaluation_imports_no_replay_training_ros_or_cli():
    offences = _offences(_layer_sources('evaluation'),
                         _imports_subpackage('replay', 'training', 'ros', 'cli', 'demo',
                                             'bench', 'experiments'))
    assert not offences, ('evaluation is the metrics and protocols that replay, the CLI and '
                          'training use, never the reverse:\n' + '\n'.join(offences))


def test_the_frame_pipeline_is_ros_free():
    sources = _layer_sources('pipeline')
    offences = _offences(sources, lambda module: _is_ros_runtime(module)
                         or _imports_subpackage('ros', 'cli', 'training')(module))
    assert not offences, ('the frame pipeline is shared by the node, replay and the demo: '
                          'no ROS, CLI or training imports:\n' + '\n'.join(offences))


def test_the_camera_room_depends_on_core_alone():
    offences = _offences(_layer_sources('camera'), lambda module: _is_ros_runtime(module)
                         or _imports_subpackage('data', 'training', 'evaluation', 'bench',
                                                'experiments', 'replay', 'pipeline', 'demo',
                                                'ros', 'cli')(module))
    assert not offences, ('camera/ (decode, the camera model) is what the node, replay, the '
                          'bag reader and training share: core only:\n' + '\n'.join(offences))


def test_the_frame_pipeline_does_not_depend_on_the_dataset_loaders():
    offences = _offences(_layer_sources('pipeline'), _imports_subpackage('data'))
    assert not offences, ("the live path is camera/ and core/; data/ is the datasets':\n"
                          + '\n'.join(offences))


def test_bench_and_experiments_import_no_ros_and_no_cli():
    for room in ('bench', 'experiments'):
        offences = _offences(_layer_sources(room), lambda module: _is_ros_runtime(module)
                             or _imports_subpackage('ros', 'cli', 'demo')(module))
        assert not offences, (f'{room}/ is ROS-free; its ROS part is tcsfm_ros/ros:\n'
                              + '\n'.join(offences))
