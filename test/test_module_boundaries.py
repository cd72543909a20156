"""The package's modules talk through public names only: none reads or sets another
module's (or another class's) private attribute, and the core imports no ROS."""
import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / 'asagao_ros'
ROS_MODULES = ('rclpy', 'builtin_interfaces', 'std_msgs', 'visualization_msgs',
               'geometry_msgs', 'rcl_interfaces', 'diagnostic_msgs', 'std_srvs')


# Standard-library names that are public API despite the underscore (documented).
DOCUMENTED_PUBLIC = {('os', '_exit')}


def _private(name):
    return name.startswith('_') and not name.startswith('__')


def _own_names(tree):
    """Private names a module defines: its functions, classes, module names, and the
    attributes it assigns on its own objects (``self._x = ...``, class fields)."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) \
                and isinstance(node.value, ast.Name) and node.value.id in ('self', 'cls'):
            own.add(node.attr)
        elif isinstance(node, ast.alias):
            own.add(node.asname or node.name.split('.')[0])
    return {name for name in own if _private(name)}


def _foreign_private_uses(path):
    tree = ast.parse(path.read_text(encoding='utf-8'))
    own = _own_names(tree)
    uses = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in own:
            owner = node.value.id if isinstance(node.value, ast.Name) else None
            if owner not in ('self', 'cls') and (owner, node.attr) not in DOCUMENTED_PUBLIC:
                uses.append(f'{path.relative_to(PACKAGE.parent)}:{node.lineno} .{node.attr}')
    return uses


def _relative_private_imports(path):
    """``from .other import _name``: a private name taken from a sibling module."""
    tree = ast.parse(path.read_text(encoding='utf-8'))
    return [f'{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.module}.{a.name}'
            for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.level > 0
            for a in node.names if _private(a.name)]


def test_no_module_reads_or_sets_another_modules_private_attributes():
    uses = []
    for path in sorted(PACKAGE.rglob('*.py')):
        uses += _foreign_private_uses(path)
    assert uses == []


def test_no_module_imports_a_private_name_of_a_sibling():
    uses = []
    for path in sorted(PACKAGE.rglob('*.py')):
        uses += _relative_private_imports(path)
    assert uses == []


def test_the_core_imports_no_ros():
    for path in sorted((PACKAGE / 'core').rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'))
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ''] if isinstance(node, ast.ImportFrom) else []
            for name in names:
                assert name.split('.')[0] not in ROS_MODULES, (path.name, name)


def _core_imports(path):
    """The core rooms (``dynamics``, ``geometry``, ...) a core module imports from."""
    tree = ast.parse(path.read_text(encoding='utf-8'))
    rooms = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level >= 2 and node.module:
            rooms.add(node.module.split('.')[0])
    return rooms


def test_the_audit_and_the_geometry_import_nothing_of_the_solvers():
    """The audit is the solvers' independent oracle: it shares only the floating-point
    geometry, and that geometry depends on no other room of the core."""
    core = PACKAGE / 'core'
    for path in sorted((core / 'audit').glob('*.py')):
        assert _core_imports(path) <= {'geometry', 'scene'}, path.name
    for path in sorted((core / 'geometry').glob('*.py')):
        assert _core_imports(path) == set(), path.name
