"""The packages depend only downward (issue 9), read off the import graph.

Static: every ``.py`` under ``ros2_ws/src/<pkg>/<pkg>/`` is parsed with ``ast`` and every
import in it (also the lazy ones inside functions) is mapped to its top-level package; a
package may import only the packages `ALLOWED` names for it, a ROS node module
(``*_node.py``) also those of `NODE_ALLOWED`. The ROS-free modules of ocm_sim and
ocm_perception (all but their nodes) import no ROS package, and each package.xml declares
exactly the ocm packages its code imports. Run time: in a fresh interpreter, importing
every module of ``ocm_core`` and of the learner core loads neither rclpy nor pybullet,
and ``ocm_core`` needs nothing but the standard library, numpy, yaml and pydantic.
"""
from __future__ import annotations

import ast
import json
import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest

SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'

#: What each package may import, written out (not "every rank below": the learner must
#: not reach into the skills, the simulator or perception, even lazily).
ALLOWED: dict[str, set[str]] = {
    'ocm_interfaces': set(),
    'ocm_core': set(),
    'ocm_ros': {'ocm_interfaces', 'ocm_core'},
    'ocm_sim': {'ocm_core'},
    'ocm_perception': {'ocm_core'},
    'ocm_skills': {'ocm_interfaces', 'ocm_core', 'ocm_ros', 'ocm_sim', 'ocm_perception'},
    'ocm_learner': {'ocm_interfaces', 'ocm_core', 'ocm_ros'},
    'ocm_experiment': {'ocm_core', 'ocm_learner'},
    'ocm_bringup': {'ocm_interfaces', 'ocm_core', 'ocm_ros', 'ocm_sim', 'ocm_perception',
                    'ocm_skills', 'ocm_learner', 'ocm_experiment'},
}
#: What a ROS node module (``<pkg>/<name>_node.py``) of a ROS-free package may import
#: besides `ALLOWED`: the ROS glue and the interfaces.
NODE_ALLOWED: dict[str, set[str]] = {
    'ocm_sim': {'ocm_ros', 'ocm_interfaces'},
    'ocm_perception': {'ocm_ros', 'ocm_interfaces'},
}
#: Packages whose modules, all but the ``*_node.py`` ones, import no ROS package.
ROS_FREE_BUT_NODES = ('ocm_sim', 'ocm_perception')
#: Top-level names that are ROS (client library and message packages).
ROS_TOPS = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs', 'geometry_msgs',
            'sensor_msgs', 'visualization_msgs', 'rosgraph_msgs', 'ocm_interfaces',
            'ocm_ros'}
#: Packages that depend on others without importing them: ocm_bringup starts every
#: package's nodes as processes (``ocm run``, the graph runner).
RUNS_OTHERS = {'ocm_bringup'}
#: What ocm_core may import besides the standard library and itself (pydantic_core is
#: pydantic's own compiled half, released with it: its errors are imported from there).
CORE_THIRD_PARTY = {'numpy', 'yaml', 'pydantic', 'pydantic_core'}


def is_node_module(path: Path) -> bool:
    """A ROS node module: ``<name>_node.py``."""
    return path.stem.endswith('_node')


def allowed_for(pkg: str, path: Path) -> set[str]:
    """The ocm packages the module at `path` of `pkg` may import."""
    extra = NODE_ALLOWED.get(pkg, set()) if is_node_module(path) else set()
    return ALLOWED[pkg] | extra


def python_packages() -> list[str]:
    """The ocm packages that have Python code (ocm_interfaces has only generated code)."""
    return sorted(p.name for p in SRC.iterdir() if (p / p.name / '__init__.py').exists())


def modules_of(pkg: str) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of `pkg`."""
    root = SRC / pkg
    out = {}
    for path in sorted((root / pkg).rglob('*.py')):
        parts = list(path.relative_to(root).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        out['.'.join(parts)] = path
    return out


def imported_tops(path: Path) -> dict[str, int]:
    """Top-level names of all absolute imports in `path` -> first line they appear on."""
    tops: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue  # relative imports stay inside the package
        for name in names:
            tops.setdefault(name.split('.')[0], node.lineno)
    return tops


def test_every_python_package_has_an_allowed_set():
    assert set(python_packages()) <= set(ALLOWED), set(python_packages()) - set(ALLOWED)
    assert {'ocm_core', 'ocm_ros', 'ocm_sim', 'ocm_learner'} <= set(python_packages())
    # Nothing may import upward: every allowed set lies below its package.
    order = list(ALLOWED)
    for pkg, allowed in ALLOWED.items():
        assert all(order.index(other) < order.index(pkg) for other in allowed), pkg


def test_the_import_scan_sees_lazy_and_from_imports(tmp_path):
    probe = tmp_path / 'probe.py'
    probe.write_text('import os.path\nfrom . import sibling\n\n\ndef lazy():\n'
                     '    from ocm_bringup.graph import Graph\n    import ocm_skills as s\n')
    assert imported_tops(probe) == {'os': 1, 'ocm_bringup': 6, 'ocm_skills': 7}


def layering_violations(pkg: str) -> list[str]:
    """``file:line: module imports pkg`` for every import `pkg` may not make."""
    bad = []
    for module, path in modules_of(pkg).items():
        allowed = allowed_for(pkg, path)
        for top, line in imported_tops(path).items():
            if top in ALLOWED and top != pkg and top not in allowed:
                bad.append(f'{path.relative_to(SRC)}:{line}: {module} imports {top} '
                           f'(allowed: {sorted(allowed)})')
    return bad


@pytest.mark.parametrize('pkg', python_packages())
def test_a_package_imports_only_its_allowed_packages(pkg):
    bad = layering_violations(pkg)
    assert not bad, f'{pkg} may import only {sorted(ALLOWED[pkg])}:\n' + '\n'.join(bad)


def test_the_check_catches_the_lazy_learner_to_skills_import(tmp_path, monkeypatch):
    """The hidden cycle of issue 9 (a lazy ``ocm_skills`` import in the learner's env)
    and a ROS import in a non-node simulator module fail; the same ROS imports in a node
    module pass."""
    for pkg, name, text, expect in (
            ('ocm_learner', 'envs.py', 'def make():\n    from ocm_skills import backends\n',
             'imports ocm_skills'),
            ('ocm_learner', 'envs.py', 'import ocm_sim.world\n', 'imports ocm_sim'),
            ('ocm_sim', 'world.py', 'from ocm_ros.qos import LATCHED_STATE_QOS\n',
             'imports ocm_ros'),
            ('ocm_sim', 'sim_node.py', 'import ocm_ros.qos\nimport ocm_interfaces.msg\n',
             None),
            ('ocm_perception', 'perception_node.py', 'import ocm_skills\n',
             'imports ocm_skills')):
        src = tmp_path / f'{len(list(tmp_path.iterdir()))}'
        root = src / pkg
        (root / pkg).mkdir(parents=True)
        (root / pkg / '__init__.py').write_text('')
        (root / pkg / name).write_text(text)
        monkeypatch.setitem(globals(), 'SRC', src)
        bad = layering_violations(pkg)
        if expect is None:
            assert bad == []
        else:
            assert len(bad) == 1 and expect in bad[0], bad


@pytest.mark.parametrize('pkg', ROS_FREE_BUT_NODES)
def test_ros_free_packages_import_ros_only_in_their_nodes(pkg):
    bad = [f'{path.relative_to(SRC)}:{line}: {top}'
           for path in modules_of(pkg).values() if not is_node_module(path)
           for top, line in imported_tops(path).items() if top in ROS_TOPS]
    assert not bad, f'only the *_node.py modules of {pkg} may import ROS:\n' + '\n'.join(bad)


def declared_ocm_dependencies(pkg: str) -> set[str]:
    """The ocm packages `pkg`'s package.xml declares (any ``*depend`` tag)."""
    root = ElementTree.parse(SRC / pkg / 'package.xml').getroot()
    return {el.text.strip() for el in root if el.tag.endswith('depend') and el.text
            and el.text.strip() in ALLOWED}


@pytest.mark.parametrize('pkg', python_packages())
def test_package_xml_declares_exactly_the_ocm_packages_imported(pkg):
    imported = {top for path in modules_of(pkg).values() for top in imported_tops(path)
                if top in ALLOWED and top != pkg}
    declared = declared_ocm_dependencies(pkg)
    assert imported <= declared, f'{pkg}/package.xml lacks {sorted(imported - declared)}'
    # A package may declare its node's dependencies before the node module exists.
    has_node = any(is_node_module(path) for path in modules_of(pkg).values())
    unused = declared - imported - (set() if has_node else NODE_ALLOWED.get(pkg, set()))
    if pkg in RUNS_OTHERS:
        unused = set()
    assert not unused, f'{pkg}/package.xml declares {sorted(unused)}, which it never imports'
    assert declared <= ALLOWED[pkg] | NODE_ALLOWED.get(pkg, set()), declared


def test_ocm_core_imports_only_the_stdlib_numpy_yaml_and_pydantic():
    allowed = set(sys.stdlib_module_names) | CORE_THIRD_PARTY | {'ocm_core', '__future__'}
    bad = [f'{path.relative_to(SRC)}:{line}: {top}'
           for path in modules_of('ocm_core').values()
           for top, line in imported_tops(path).items() if top not in allowed]
    assert not bad, '\n'.join(bad)


_LOADED = r"""
import builtins, importlib, json, sys
direct, real_import = {}, builtins.__import__

def recording_import(name, globals=None, locals=None, fromlist=(), level=0):
    importer = (globals or {}).get('__name__') or ''
    if level == 0 and importer.split('.')[0].startswith('ocm_'):
        direct.setdefault(importer.split('.')[0], set()).add(name.split('.')[0])
    return real_import(name, globals, locals, fromlist, level)

builtins.__import__ = recording_import
before = set(sys.modules)
for name in json.loads(sys.argv[1]):
    importlib.import_module(name)
print(json.dumps({'loaded': sorted({m.split('.')[0] for m in set(sys.modules) - before}),
                  'direct': {k: sorted(v) for k, v in direct.items()}}))
"""


def _import_in_a_fresh_interpreter(modules: list[str]) -> tuple[set[str], dict]:
    """Import `modules` in a new interpreter: (top-level modules it loaded, package ->
    top-level names the package's own code imported while doing so)."""
    res = subprocess.run([sys.executable, '-c', _LOADED, json.dumps(modules)],
                         capture_output=True, text=True, timeout=240, env=dict(os.environ))
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    return set(out['loaded']), {k: set(v) for k, v in out['direct'].items()}


def _core_modules() -> list[str]:
    return list(modules_of('ocm_core'))


def _learner_core_modules() -> list[str]:
    """Every module of ocm_learner but its ROS nodes (``*_node.py``)."""
    return [m for m, path in modules_of('ocm_learner').items() if not is_node_module(path)]


def test_the_model_and_learner_cores_load_neither_rclpy_nor_pybullet():
    modules = _core_modules() + _learner_core_modules()
    assert 'ocm_learner.algos.ppo' in modules and 'ocm_core.task' in modules
    loaded, _ = _import_in_a_fresh_interpreter(modules)
    assert {'ocm_core', 'ocm_learner', 'torch'} <= loaded  # the probe did import them
    assert not loaded & {'rclpy', 'pybullet', 'rcl_interfaces', 'ocm_ros', 'ocm_sim',
                         'ocm_skills'}, sorted(loaded)


def test_ocm_core_imports_nothing_else_at_run_time():
    """Every import statement ocm_core's code runs while all its modules load (what
    numpy, yaml and pydantic load for themselves is theirs)."""
    loaded, direct = _import_in_a_fresh_interpreter(_core_modules())
    assert 'ocm_core' in loaded and {'numpy', 'yaml'} <= direct['ocm_core']
    allowed = set(sys.stdlib_module_names) | CORE_THIRD_PARTY | {'ocm_core'}
    assert direct['ocm_core'] <= allowed, sorted(direct['ocm_core'] - allowed)


def test_the_build_hash_sees_a_setup_py_change_but_not_a_module_edit(tmp_path):
    """bootstrap.sh rebuilds when scripts/src_hash.sh changes. setup.py was hashed by
    name only, like the modules, so a new entry point (console_main) was never built."""
    import shutil

    script = Path(__file__).resolve().parents[1] / 'scripts' / 'src_hash.sh'
    tree = tmp_path / 'src' / 'pkg'
    (tree / 'pkg').mkdir(parents=True)
    (tree / 'setup.py').write_text("entry_points={'console_scripts': ['a = pkg.cli:main']}\n")
    (tree / 'pkg' / 'cli.py').write_text('def main():\n    return 0\n')
    (tree / 'package.xml').write_text('<package/>\n')

    def digest() -> str:
        return subprocess.run(['bash', str(script), str(tmp_path / 'src')], check=True,
                              capture_output=True, text=True).stdout.strip()

    first = digest()
    (tree / 'pkg' / 'cli.py').write_text('def main():\n    return 1\n')
    assert digest() == first  # served through the symlink install, no rebuild
    (tree / 'setup.py').write_text("entry_points={'console_scripts': ['a = pkg.cli:run']}\n")
    second = digest()
    assert second != first
    (tree / 'package.xml').write_text('<package version="2"/>\n')
    third = digest()
    assert third != second
    shutil.copy(tree / 'pkg' / 'cli.py', tree / 'pkg' / 'new.py')
    assert digest() != third  # a new module needs a build
