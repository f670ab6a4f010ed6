"""The packages depend only downward (issue 9), read off the import graph.

Static: every ``.py`` under ``ros2_ws/src/<pkg>/<pkg>/`` is parsed with ``ast`` and every
import in it (also the lazy ones inside functions) is mapped to its top-level package; a
package may import only the packages below it (`ALLOWED`), never one of its own rank or
above. Run time: in a fresh interpreter, importing every module of ``ocm_core`` and of the
learner core loads neither rclpy nor pybullet, and ``ocm_core`` needs nothing but the
standard library, numpy, yaml and pydantic.
"""
from __future__ import annotations

import ast
import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'

#: Bottom to top; packages of one rank may not import each other.
RANKS = (
    ('ocm_interfaces', 'ocm_core'),
    ('ocm_ros', 'ocm_sim'),
    ('ocm_perception',),
    ('ocm_skills',),
    ('ocm_learner',),
    ('ocm_experiment',),
    ('ocm_bringup',),
)
RANK = {pkg: rank for rank, pkgs in enumerate(RANKS) for pkg in pkgs}
#: What each package may import: everything below it, except that the simulator sits
#: on the model alone (it knows no ROS message).
ALLOWED = {pkg: {other for other, r in RANK.items() if r < rank} for pkg, rank in RANK.items()}
ALLOWED['ocm_sim'] = {'ocm_core'}
#: Known exceptions (importer, imported): none.
EXCEPTIONS: set[tuple[str, str]] = set()
#: What ocm_core may import besides the standard library and itself (pydantic_core is
#: pydantic's own compiled half, released with it: its errors are imported from there).
CORE_THIRD_PARTY = {'numpy', 'yaml', 'pydantic', 'pydantic_core'}
#: The learner core: every module of ocm_learner but its ROS node.
LEARNER_NODES = {'ocm_learner.reward_node'}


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


def test_every_python_package_has_a_rank():
    assert set(python_packages()) <= set(RANK), set(python_packages()) - set(RANK)
    assert {'ocm_core', 'ocm_ros', 'ocm_sim', 'ocm_learner'} <= set(python_packages())


def test_the_import_scan_sees_lazy_and_from_imports(tmp_path):
    probe = tmp_path / 'probe.py'
    probe.write_text('import os.path\nfrom . import sibling\n\n\ndef lazy():\n'
                     '    from ocm_bringup.graph import Graph\n    import ocm_skills as s\n')
    assert imported_tops(probe) == {'os': 1, 'ocm_bringup': 6, 'ocm_skills': 7}


@pytest.mark.parametrize('pkg', python_packages())
def test_a_package_imports_only_packages_below_it(pkg):
    bad = []
    for module, path in modules_of(pkg).items():
        for top, line in imported_tops(path).items():
            if top in RANK and top != pkg and top not in ALLOWED[pkg] \
                    and (pkg, top) not in EXCEPTIONS:
                bad.append(f'{path.relative_to(SRC)}:{line}: {module} imports {top}')
    assert not bad, f'{pkg} may import only {sorted(ALLOWED[pkg])}:\n' + '\n'.join(bad)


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
    return [m for m in modules_of('ocm_learner') if m not in LEARNER_NODES]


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
