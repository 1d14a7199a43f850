"""The core is ROS-free and depends on no other part of the package."""

import ast
import os

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORE_DIR = os.path.join(REPO_ROOT, 'tcsfm_ros', 'core')

# Top-level modules that core must never import.
FORBIDDEN_MODULES = {'rclpy', 'rosbags', 'tf2_ros', 'launch', 'cv_bridge'}
# Sub-packages of tcsfm_ros that depend on core and so must not be imported by it.
FORBIDDEN_SUBPACKAGES = {'ros', 'cli', 'training', 'evaluation', 'data'}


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
