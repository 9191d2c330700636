"""The package's import rules, read from the source (every import, function-level ones too):

- no import cycle between the package's modules;
- ``multicam_drive.core`` imports neither rclpy, message packages, torch, onnxruntime nor
  mujoco, and none of the package's outer layers (nodes, bridges, models, graph, tools, sim);
- ``msg_bridges`` knows messages and the core, never nodes, tools or the graph;
- nothing below the nodes imports a node module.

``python -m pytest test/test_architecture.py -q -s`` also prints the layer graph.
"""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# source folder -> import name (setup.py maps the top-level folders under one root)
FOLDERS = {'multicam_drive': 'multicam_drive', 'drive_nodes': 'multicam_drive.drive_nodes',
           'msg_bridges': 'multicam_drive.msg_bridges', 'models': 'multicam_drive.models'}
THIRD_PARTY_BANNED_IN_CORE = ('rclpy', 'torch', 'onnxruntime', 'openvino', 'mujoco',
                              'sensor_msgs', 'std_msgs', 'geometry_msgs', 'nav_msgs',
                              'builtin_interfaces', 'rcl_interfaces', 'diagnostic_msgs',
                              'rosgraph_msgs', 'foxglove')
OUTER_LAYERS = ('multicam_drive.drive_nodes', 'multicam_drive.msg_bridges',
                'multicam_drive.models', 'multicam_drive.graph', 'multicam_drive.tools',
                'multicam_drive.sim', 'multicam_drive.bags', 'multicam_drive.view',
                'multicam_drive.review')


def _modules() -> dict[str, Path]:
    mods = {}
    for folder, name in FOLDERS.items():
        for path in (ROOT / folder).rglob('*.py'):
            rel = path.relative_to(ROOT / folder).with_suffix('')
            parts = [p for p in rel.parts if p != '__init__']
            mods['.'.join([name, *parts])] = path
    return mods


def _imports(path: Path, module: str, known: set[str]) -> set[str]:
    """Every module ``path`` imports (absolute names), at any nesting level."""
    out = set()
    is_pkg = path.name == '__init__.py'
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split('.') if is_pkg else module.split('.')[:-1]
                base = base[:len(base) - node.level + 1]
                pkg = '.'.join(base + ([node.module] if node.module else []))
            else:
                pkg = node.module or ''
            out.add(pkg)
            out.update(f'{pkg}.{a.name}' for a in node.names if f'{pkg}.{a.name}' in known)
    return out


def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    mods = _modules()
    known = set(mods)
    internal, external = {}, {}
    for mod, path in mods.items():
        imps = _imports(path, mod, known)
        internal[mod] = {i for i in imps if i in known and i != mod}
        external[mod] = {i.split('.')[0] for i in imps if i.split('.')[0] != 'multicam_drive'}
    return internal, external


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package_parents(mod: str) -> set[str]:
    """A package's ``__init__`` runs before its submodules: importing a.b.c imports a.b."""
    parts = mod.split('.')
    return {'.'.join(parts[:i]) for i in range(2, len(parts))}


def test_the_scan_sees_the_whole_package():
    internal, _ = _graph()
    assert len(internal) > 60
    assert 'multicam_drive.core.indicators' in internal
    assert 'multicam_drive.models.runtime' in internal['multicam_drive.drive_nodes.perception']


def test_no_import_cycles():
    internal, _ = _graph()
    # a package's __init__ re-exports its submodules, so a submodule that imports a sibling
    # runs its own package's __init__ first: that edge (module -> its own parent package) is
    # how Python packages work, not a cycle between modules, and is left out
    graph = {m: {i for i in imps if i not in _package_parents(m)} for m, imps in internal.items()}
    assert _cycles(graph) == []


def test_cycle_finder_finds_a_cycle():
    assert _cycles({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}) == [['a', 'b', 'c']]


def test_core_imports_no_ros_no_runtimes_no_outer_layer():
    internal, external = _graph()
    core = [m for m in internal if m.startswith('multicam_drive.core')]
    assert len(core) >= 8
    bad = {m: sorted(set(external[m]) & set(THIRD_PARTY_BANNED_IN_CORE)) for m in core}
    assert {m: b for m, b in bad.items() if b} == {}
    outer = {m: sorted(i for i in internal[m] if i.startswith(OUTER_LAYERS)) for m in core}
    assert {m: o for m, o in outer.items() if o} == {}


def test_bridges_never_import_nodes_tools_or_graph():
    internal, _ = _graph()
    above = ('multicam_drive.drive_nodes', 'multicam_drive.tools', 'multicam_drive.graph',
             'multicam_drive.models', 'multicam_drive.sim')
    bad = {m: sorted(i for i in imps if i.startswith(above))
           for m, imps in internal.items() if m.startswith('multicam_drive.msg_bridges')}
    assert {m: b for m, b in bad.items() if b} == {}


def test_only_nodes_import_node_modules():
    internal, external = _graph()
    # what the rest of the package may know of the nodes, their contract: the parameter
    # tables (the params-file validator), the QoS profiles (tools that publish to them) and
    # the DDS transport defaults (tools that start them). None defines a node, and the
    # tables import no rclpy at all.
    contract = {'multicam_drive.drive_nodes.params', 'multicam_drive.drive_nodes.qos',
                'multicam_drive.drive_nodes.transport'}
    bad = {m: sorted(i for i in imps if i.startswith('multicam_drive.drive_nodes')
                     and i not in contract and i != 'multicam_drive.drive_nodes')
           for m, imps in internal.items() if not m.startswith('multicam_drive.drive_nodes')}
    assert {m: b for m, b in bad.items() if b} == {}
    node_code = {m: sorted(i for i in internal[m] if i.startswith('multicam_drive.drive_nodes')
                           and i not in contract) for m in contract if m in internal}
    assert {m: n for m, n in node_code.items() if n} == {}
    assert 'multicam_drive.drive_nodes.params' in internal
    assert 'rclpy' not in external['multicam_drive.drive_nodes.params']


def test_nodes_never_import_the_command_line():
    internal, _ = _graph()
    bad = {m: sorted(i for i in imps if i.startswith('multicam_drive.tools'))
           for m, imps in internal.items() if m.startswith('multicam_drive.drive_nodes')}
    assert {m: b for m, b in bad.items() if b} == {}
    assert 'multicam_drive.view.foxglove' in internal['multicam_drive.drive_nodes.live_view']


def test_layer_graph_has_the_core_at_the_bottom():
    internal, _ = _graph()
    layers = defaultdict(set)

    def layer(m):
        parts = m.split('.')
        return '.'.join(parts[:2]) if len(parts) > 1 else m

    for m, imps in internal.items():
        for i in imps:
            if layer(i) != layer(m):
                layers[layer(m)].add(layer(i))
    for src in sorted(layers):
        print(f'{src} -> {", ".join(sorted(layers[src]))}')
    # the core depends on no other layer; every layer that uses the core sits above it
    assert 'multicam_drive.core' not in layers
    assert {src for src, deps in layers.items() if 'multicam_drive.core' in deps} >= {
        'multicam_drive.drive_nodes', 'multicam_drive.msg_bridges', 'multicam_drive.sim',
        'multicam_drive.tools'}
