"""No hidden state: one class per name, no environment set on import, no private name borrowed.

Issue 31's three rules over ``tcsfm_ros/``, each with a self-test on a bad snippet:

* no class name is defined twice (a reader meeting ``Frame`` must know which one it is);
* importing a module changes no environment variable (the process's entry points set what
  they need, e.g. ``OMP_WAIT_POLICY``, in their ``main()``), and those entry points do set
  OpenMP's waiting policy before torch loads;
* no module uses a ``_private`` name of another module of the package: imported from it,
  read off it (``module._x``), or read off one of its objects (``obj._x`` where ``_x`` is
  defined only in other modules; ``self._x`` is a class's own, inherited or not);
* and no edge the import graph cannot see: ``bench/`` starts no process of ``ros/`` or
  ``cli/`` (``python -m tcsfm_ros.ros...``); those are handed to it by ``tcsfm bench``.
"""

import ast
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import textwrap

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'tcsfm_ros'


def package_modules(root=REPO_ROOT, package=PACKAGE):
    """Return ``{dotted module name: path}`` of every ``.py`` file under ``root/package``."""
    modules = {}
    for path in sorted((Path(root) / package).rglob('*.py')):
        parts = list(path.relative_to(root).with_suffix('').parts)
        if '__pycache__' in parts:
            continue
        if parts[-1] == '__init__':
            parts = parts[:-1]
        modules['.'.join(parts)] = path
    return modules


def _tree(path):
    return ast.parse(Path(path).read_text(encoding='utf-8'), filename=str(path))


# -- one class per name ---------------------------------------------------------------------
def class_definitions(modules):
    """Return ``{class name: ['module:line', ...]}`` of every class defined in ``modules``."""
    found = {}
    for name, path in modules.items():
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.ClassDef):
                found.setdefault(node.name, []).append(f'{name}:{node.lineno}')
    return found


def twice_defined(modules):
    """Return the ``class name: places`` lines of the names defined more than once."""
    return [f'{name}: {", ".join(places)}'
            for name, places in sorted(class_definitions(modules).items()) if len(places) > 1]


def test_the_class_rule_finds_a_name_defined_twice(tmp_path):
    (tmp_path / 'pkg').mkdir()
    (tmp_path / 'pkg' / 'a.py').write_text('class Frame:\n    pass\n\n\nclass Only:\n    pass\n')
    (tmp_path / 'pkg' / 'b.py').write_text('def f():\n    class Frame:\n        pass\n')
    assert twice_defined(package_modules(tmp_path, 'pkg')) == ['Frame: pkg.a:1, pkg.b:2']


def test_no_class_name_is_defined_twice():
    twice = twice_defined(package_modules())
    assert not twice, 'class names defined more than once in tcsfm_ros/:\n' + '\n'.join(twice)


# -- no environment change on import --------------------------------------------------------
#: Run in a fresh interpreter: import each module named on stdin (JSON) in turn and report
#: every environment variable its import added, changed or removed.
IMPORT_PROBE = textwrap.dedent("""
    import importlib, json, os, sys
    names, libraries = json.loads(sys.stdin.read())
    for library in libraries:  # their own import-time changes (cv2: LD_LIBRARY_PATH) first
        try:
            importlib.import_module(library)
        except Exception:
            pass
    changes = {}
    for name in names:
        before = dict(os.environ)
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as error:  # a library this installation lacks: not run
            if not (error.name or '').startswith('tcsfm_ros'):
                continue
            changes[name] = ['import failed: %s' % error]
            continue
        except Exception as error:
            changes[name] = ['import failed: %s: %s' % (type(error).__name__, error)]
            continue
        after = dict(os.environ)
        changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        if changed:
            changes[name] = ['%s: %r -> %r' % (k, before.get(k), after.get(k)) for k in changed]
    print(json.dumps(changes))
""")


def third_party_imports(modules, package=PACKAGE):
    """Return the top-level names of the libraries ``modules`` import, sorted (not ``package``)."""
    names = set()
    for path in modules.values():
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module.split('.')[0])
    return sorted(names - {package})


def environment_changes(names, path=REPO_ROOT, libraries=()):
    """Return ``{module: [what its import changed in os.environ]}`` (a fresh interpreter).

    ``libraries`` (third-party modules) are imported first, so what they change themselves
    as they load (OpenCV prepends its folder to ``LD_LIBRARY_PATH``) is not charged to the
    package. The modules are then imported one after the other, each after those before it,
    so a change is charged to the first module whose import makes it; one that needs a
    library this installation lacks (rclpy outside ROS) is left out. ``OMP_WAIT_POLICY`` is
    removed from the interpreter's environment first, so that setting it shows.
    """
    env = {k: v for k, v in os.environ.items() if k != 'OMP_WAIT_POLICY'}
    env['PYTHONPATH'] = os.pathsep.join([str(path)] + [p for p in [env.get('PYTHONPATH')] if p])
    done = subprocess.run([sys.executable, '-c', IMPORT_PROBE],
                          input=json.dumps([list(names), list(libraries)]),
                          capture_output=True, text=True, timeout=600, env=env, cwd=str(path))
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_environment_rule_finds_an_import_that_sets_a_variable(tmp_path):
    (tmp_path / 'pkg').mkdir()
    (tmp_path / 'pkg' / '__init__.py').write_text('')
    (tmp_path / 'pkg' / 'quiet.py').write_text('import os\nPATH = os.environ.get("PATH")\n')
    (tmp_path / 'pkg' / 'loud.py').write_text(
        'import os\nos.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")\n')
    (tmp_path / 'pkg' / 'broken.py').write_text('raise RuntimeError("at import")\n')
    (tmp_path / 'pkg' / 'extra.py').write_text('import not_installed_anywhere  # noqa\n')
    changes = environment_changes(['pkg', 'pkg.quiet', 'pkg.loud', 'pkg.broken', 'pkg.extra'],
                                  tmp_path, ['json'])
    assert changes == {'pkg.loud': ["OMP_WAIT_POLICY: None -> 'PASSIVE'"],
                       'pkg.broken': ['import failed: RuntimeError: at import']}


def test_importing_a_module_changes_no_environment_variable():
    modules = package_modules()
    names = sorted(modules)
    assert 'tcsfm_ros.ros.vo_node' in names and 'tcsfm_ros.cli.main' in names
    changes = environment_changes(names, libraries=third_party_imports(modules))
    assert not changes, 'importing these changed the environment (or failed):\n' + '\n'.join(
        f'{name}: {"; ".join(what)}' for name, what in sorted(changes.items()))


#: Run in a fresh interpreter with ``OMP_WAIT_POLICY`` unset: call an entry point's main()
#: and report the policy in the environment when torch is first imported (then stop there).
ENTRY_PROBE = textwrap.dedent("""
    import importlib, importlib.abc, os, sys

    class AtTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == 'torch':
                print('OMP_WAIT_POLICY at import torch:', os.environ.get('OMP_WAIT_POLICY'))
                sys.stdout.flush()
                os._exit(0)
            return None

    module, argv = sys.argv[1], sys.argv[2:]
    entry = importlib.import_module(module)
    assert 'torch' not in sys.modules, module + ' imports torch before its main() runs'
    sys.meta_path.insert(0, AtTorch())
    entry.main(argv)
    print('main() returned without importing torch')
""")

#: The process entry points (console scripts and ``python -m`` modules) and arguments that
#: make them import torch.
ENTRY_POINTS = [
    ('tcsfm_ros.cli.main', ['replay', 'missing.bag', '--model', 'missing.pt']),
    ('tcsfm_ros.cli.bench', ['--sections', 'speed', '--out', 'unused']),
    ('tcsfm_ros.cli.train', ['--config', 'missing.yaml']),
    ('tcsfm_ros.ros.vo_node_main', ['--ros-args', '-p', 'model_path:=missing.pt']),
    ('tcsfm_ros.ros.bench_node', ['--driver', 'missing.json']),
    # Any JSON file: writing the checkpoint imports torch before it reads the layout.
    ('tcsfm_ros.evaluation.reference_weights', ['benchmarks/node.json', 'unused.pt']),
]


def policy_at_torch_import(module, argv, path=REPO_ROOT):
    """Return the line the entry probe prints for ``module``'s main(argv)."""
    env = {k: v for k, v in os.environ.items() if k != 'OMP_WAIT_POLICY'}
    env['PYTHONPATH'] = os.pathsep.join([str(path)] + [p for p in [env.get('PYTHONPATH')] if p])
    done = subprocess.run([sys.executable, '-c', ENTRY_PROBE, module, *argv],
                          capture_output=True, text=True, timeout=300, env=env, cwd=str(path))
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip().splitlines()[-1]


def test_the_entry_probe_sees_a_main_that_sets_the_policy_too_late(tmp_path):
    # A module that imports torch as it is imported (as tcsfm_ros.ros.vo_node does) cannot
    # set the policy in its own main(): which is why vo_node's console script is
    # ros/vo_node_main. One that never sets it is seen too.
    (tmp_path / 'heavy.py').write_text(
        'import os\nimport torch\n\n\ndef main(argv):\n'
        '    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"\n')
    with pytest.raises(AssertionError, match='imports torch before its main'):
        policy_at_torch_import('heavy', [], tmp_path)
    (tmp_path / 'unset.py').write_text('def main(argv):\n    import torch  # noqa: F401\n')
    assert policy_at_torch_import('unset', [], tmp_path) == \
        'OMP_WAIT_POLICY at import torch: None'


@pytest.mark.parametrize('module, argv', ENTRY_POINTS, ids=[m for m, _ in ENTRY_POINTS])
def test_every_entry_point_sets_passive_waiting_before_torch_loads(module, argv):
    assert policy_at_torch_import(module, argv) == 'OMP_WAIT_POLICY at import torch: PASSIVE'


def test_the_console_scripts_are_the_light_entry_points():
    setup = (REPO_ROOT / 'setup.py').read_text()
    assert "'vo_node = tcsfm_ros.ros.vo_node_main:main'" in setup
    assert "'tcsfm = tcsfm_ros.cli.main:main'" in setup


def test_the_commands_size_torchs_pools_once_from_set_and_only_when_named():
    import torch

    from tcsfm_ros.cli.arguments import size_torch_pools
    from tcsfm_ros.core.config import ConfigError
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        size_torch_pools({'egomotion.iterations': 1})  # not named: torch's own choice stands
        assert torch.get_num_threads() == 2
        size_torch_pools({'inference.threads': 1})
        assert torch.get_num_threads() == 1
        with pytest.raises(ConfigError, match='inference.threads'):
            size_torch_pools({'inference.threads': -1})
    finally:
        torch.set_num_threads(before)


# -- no private name of another module -------------------------------------------------------
def _private(name):
    return name.startswith('_') and not (name.startswith('__') and name.endswith('__'))


def defined_private_names(tree):
    """Return the ``_names`` a module defines: its functions, classes, assignments, attributes.

    Module and class level (functions, classes, assigned names), and attributes the module
    assigns (``self._x = ...``).
    """
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.arg):
            names.add(node.arg)
    return {name for name in names if _private(name)}


def _package_aliases(tree, modules):
    """Return ``{local name: module}`` of the package's modules ``tree`` imports as names."""
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in modules and alias.asname:
                    aliases[alias.asname] = alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for alias in node.names:
                dotted = f'{node.module}.{alias.name}'
                if dotted in modules:
                    aliases[alias.asname or alias.name] = dotted
    return aliases


def private_uses(modules, package=PACKAGE):
    """Return ``'module:line what'`` for every private name borrowed across modules.

    Borrowing: ``from package.m import _x``; ``m._x`` on an imported module of the package;
    ``obj._x`` where ``_x`` is defined in other modules of the package and not in this one.
    ``self._x`` and ``cls._x`` are a class's own members (inherited ones too: a base class's
    protected helper is part of what it offers its subclasses).
    """
    trees = {name: _tree(path) for name, path in modules.items()}
    defined = {name: defined_private_names(tree) for name, tree in trees.items()}
    offences = []
    for name, tree in trees.items():
        aliases = _package_aliases(tree, modules)
        elsewhere = set().union(*(d for other, d in defined.items() if other != name))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level \
                    and node.module.split('.')[0] == package:
                for alias in node.names:
                    if _private(alias.name):
                        offences.append((name, node.lineno, f'imports {alias.name} from '
                                                            f'{node.module}'))
            elif isinstance(node, ast.Attribute) and _private(node.attr):
                owner = node.value
                if isinstance(owner, ast.Name) and owner.id in aliases:
                    offences.append((name, node.lineno,
                                     f'reads {aliases[owner.id]}.{node.attr}'))
                elif node.attr not in defined[name] and node.attr in elsewhere \
                        and not (isinstance(owner, ast.Name) and owner.id in ('self', 'cls')):
                    where = sorted(o for o, d in defined.items() if node.attr in d and o != name)
                    offences.append((name, node.lineno, f'reads {ast.unparse(owner)}.{node.attr} '
                                     f'({node.attr} is defined in {", ".join(where)})'))
    return [f'{name}:{line} {what}' for name, line, what in sorted(offences)]


def test_the_private_rule_finds_each_kind_of_borrowing(tmp_path):
    (tmp_path / 'pkg').mkdir()
    (tmp_path / 'pkg' / '__init__.py').write_text('')
    (tmp_path / 'pkg' / 'core.py').write_text(textwrap.dedent("""
        _CACHE = {}


        def _helper():
            return 1


        class Node:
            def __init__(self):
                self._counters = 0
                self.public = 1
    """))
    (tmp_path / 'pkg' / 'user.py').write_text(textwrap.dedent("""
        from pkg import core
        from pkg.core import _helper, Node
        import pkg.core as core_module


        class Own:
            def __init__(self):
                self._mine = 0

            def read(self, node):
                return self._mine, node.public, node._counters


        def use():
            core._CACHE.clear()
            return core_module._helper(), _helper(), Node()._counters, Own()._mine
    """))
    offences = private_uses(package_modules(tmp_path, 'pkg'), 'pkg')
    assert [line.split(' (')[0] for line in offences] == [
        'pkg.user:3 imports _helper from pkg.core',
        'pkg.user:12 reads node._counters',
        'pkg.user:16 reads pkg.core._CACHE',
        'pkg.user:17 reads Node()._counters',
        'pkg.user:17 reads pkg.core._helper'], offences


def test_no_module_uses_a_private_name_of_another():
    # The benchmark scripts of benchmarks/ are users of the package too.
    scripts = {f'benchmarks.{path.stem}': path
               for path in sorted((REPO_ROOT / 'benchmarks').glob('*.py'))}
    offences = private_uses({**package_modules(), **scripts})
    assert not offences, ('private names used across modules of tcsfm_ros/ (make them '
                          'public, or give the module a public seam):\n' + '\n'.join(offences))


# -- no process edge the import graph cannot see ------------------------------------------------
#: A module of ros/ or cli/ named as a process to start: ``-m tcsfm_ros.ros.x`` in a command
#: line, or a string that is such a module's name (an argv item).
STARTS_ROS_OR_CLI = re.compile(r'(^|-m\s+)tcsfm_ros\.(ros|cli)(\.\w+)*(\s|$)')


def _docstrings(tree):
    """Return the ids of the docstring constants of ``tree`` (they name modules to a reader)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) \
                and node.body and isinstance(node.body[0], ast.Expr) \
                and isinstance(node.body[0].value, ast.Constant):
            found.add(id(node.body[0].value))
    return found


def process_edges(modules):
    """Return ``'module:line starts ...'`` for every string that starts a ros/ or cli/ module."""
    edges = []
    for name, path in modules.items():
        tree = _tree(path)
        docstrings = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and id(node) not in docstrings and STARTS_ROS_OR_CLI.search(node.value):
                edges.append((name, node.lineno, node.value.strip()))
    return [f'{name}:{line} starts {what!r}' for name, line, what in sorted(edges)]


def test_the_process_rule_finds_a_command_line_naming_ros_or_cli(tmp_path):
    (tmp_path / 'pkg').mkdir()
    (tmp_path / 'pkg' / 'node.py').write_text(textwrap.dedent("""
        \"\"\"Started as python -m tcsfm_ros.ros.bench_node (a docstring says so: fine).\"\"\"
        import sys
        SKIPPED = 'no harness (tcsfm bench runs tcsfm_ros.ros.bench_node)'


        def start(spec):
            inner = f'ROS_DOMAIN_ID=9 {sys.executable} -m tcsfm_ros.ros.bench_node --driver {spec}'
            return [sys.executable, '-m', 'tcsfm_ros.cli.main', 'replay'], inner
    """))
    assert process_edges(package_modules(tmp_path, 'pkg')) == [
        "pkg.node:8 starts '-m tcsfm_ros.ros.bench_node --driver'",
        "pkg.node:9 starts 'tcsfm_ros.cli.main'"]


def test_the_bench_starts_no_process_of_ros_or_cli():
    bench = {name: path for name, path in package_modules().items()
             if name.startswith('tcsfm_ros.bench')}
    assert bench, 'no modules under tcsfm_ros/bench'
    edges = process_edges(bench)
    assert not edges, ('bench/ starts ros/ or cli/ as a process (a cycle the import graph '
                       'cannot see: hand it in from tcsfm bench):\n' + '\n'.join(edges))
