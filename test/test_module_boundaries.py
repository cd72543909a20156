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


# What each room of the core may import of the others: the shared geometry and linear
# algebra beneath everything, the scene above them (of the rest it reads only the
# parameter table, for which keys are fixed at start), each solver over the scene, the
# audit apart. The Model (core/model.py) ties the scene to the solvers' set-up.
ROOMS_MAY_IMPORT = {
    'geometry': set(),
    'linalg': set(),
    'scene': {'geometry', 'parameters'},
    'dynamics': {'scene', 'geometry'},
    'newton': {'scene', 'geometry', 'linalg'},
    'audit': {'scene', 'geometry'},
}


def _core_imports(path):
    """The parts of the core (a room such as ``geometry``, or a top-level module such as
    ``parameters``) that the core module at ``path`` imports from, its own room left out."""
    core = PACKAGE / 'core'
    here = path.relative_to(core).parts[:-1]    # the module's package below core
    tree = ast.parse(path.read_text(encoding='utf-8'))
    parts = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(here)[:len(here) - (node.level - 1)] if node.level > 1 else list(here)
                if node.level - 1 > len(here):
                    continue    # above the core
                target = base + (node.module.split('.') if node.module else [])
                names = [target + [a.name] for a in node.names] if not target else [target]
            elif (node.module or '').startswith('asagao_ros.core.'):
                names = [node.module.split('.')[2:]]
            else:
                continue
        elif isinstance(node, ast.Import):
            names = [a.name.split('.')[2:] for a in node.names
                     if a.name.startswith('asagao_ros.core.')]
        else:
            continue
        for name in names:
            if name and (not here or name[0] != here[0]):
                parts.add(name[0])
    return parts


def test_each_room_of_the_core_imports_only_the_rooms_beneath_it():
    """The layout is the architecture: the scene imports no solver, the geometry and the
    linear algebra no other room, each solver only the scene and what it computes with, and
    the audit (the solvers' independent oracle) only the scene and the floating-point
    geometry."""
    core = PACKAGE / 'core'
    for room, allowed in ROOMS_MAY_IMPORT.items():
        files = sorted((core / room).glob('*.py'))
        assert files, room
        for path in files:
            assert _core_imports(path) <= allowed, (room, path.name, _core_imports(path))
