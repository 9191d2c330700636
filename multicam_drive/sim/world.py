"""Procedural worlds from a seed: road graph, raster masks, lane paths, obstacle layout.

Pure numpy + OpenCV (no MuJoCo, no rclpy). A world is a jittered 3 x 3 grid of nodes joined by
axis-aligned two-lane roads (a random spanning tree plus extra edges), so it has straight
roads, curves (corner nodes are drawn as true arcs of radius ``CORNER_RADIUS``), T and X
junctions and dead ends. Right-hand traffic: a vehicle drives ``LANE_W / 2`` to the right of
the road centre line.

World frame: x east, y north, metres, the world covers ``[0, size] x [0, size]``. Rasters
(``road_mask``, ``texture``) are indexed ``[iy, ix]`` with ``iy = floor(y / res)`` (row 0 is
the southern edge).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

LANE_W = 1.25            # lane width, m (two lanes per road)
ROAD_HALF = LANE_W       # half the road width, m
KERB_W = 0.15            # painted kerb strip beside the road surface, m
SIDEWALK_W = 1.0         # sidewalk beyond the kerb, m
CORNER_RADIUS = 3.0      # centre-line radius of curves at corner nodes, m
JUNCTION_TRIM = ROAD_HALF  # lane paths turn inside the junction square
DEADEND_TRIM = 0.6       # U-turn centre this far before a dead-end node, m
DEADEND_CAP = 0.5        # the road surface extends this far past a dead-end node, m
RES = 0.05               # raster resolution, m per pixel
GRID = 3                 # nodes per side
SPACING = 14.0           # nominal node spacing, m
MARGIN = 8.0             # node distance from the world edge, m
EGO_HALF_W = 0.25        # ego half width (AgileX Scout mini class), m
EGO_HALF_L = 0.3         # ego half length, m

SCENARIOS = ('simple', 'complex')
OBSTACLE_KINDS = ('box', 'cone', 'barricade', 'parked_car')   # the static obstacles
AVOID_KINDS = OBSTACLE_KINDS + ('pedestrian',)                # the avoid task's obstacles
AVOID_DISTANCE_RANGE = (1.0, 2.0)   # m, free gap from the robot's front to the obstacle
AVOID_PASS_M = 2.0                  # m past the obstacle's far side: the avoid task is passed
AVOID_START_S = 0.5                 # m, the robot centre's arc length on the course at the start
AVOID_CLEAR_M = 4.0                 # m, no other obstacle this close to the course


@dataclass
class Obstacle:
    """A static obstacle: an oriented box footprint plus the boxes/cylinders that draw it."""

    kind: str                      # OBSTACLE_KINDS, or 'pedestrian' (standing, avoid task)
    x: float
    y: float
    yaw: float
    half: tuple[float, float]      # footprint half extents along its own x / y, m
    height: float
    rgba: tuple[float, float, float, float]
    edge: int = -1                 # index into World.edges
    parts: list = field(default_factory=list)  # (type, size(3), pos(3), rgba) in body frame


@dataclass
class Pedestrian:
    """A pedestrian crossing one road back and forth (a mocap body)."""

    a: np.ndarray                  # one kerb-side end of its crossing, world xy
    b: np.ndarray                  # the other end
    speed: float
    pause: float
    phase: float
    height: float
    radius: float
    rgba: tuple[float, float, float, float]


@dataclass
class Car:
    """A car driving its lane along a random walk of the road graph (a mocap body)."""

    nodes: list[int]
    speed: float
    s0: float
    half: tuple[float, float]
    height: float
    rgba: tuple[float, float, float, float]
    # a distractor car (distract_world): each episode SimEnv puts it on the opposite lane of
    # the ego's route, coming toward the ego, instead of driving ``nodes``
    passing: bool = False


@dataclass
class Building:
    x: float
    y: float
    hx: float
    hy: float
    hz: float
    rgba: tuple[float, float, float, float]


@dataclass
class Appearance:
    """Domain-randomised appearance of one world/episode."""

    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    light_diffuse: float = 0.55
    ambient: float = 0.35
    headlight: float = 0.15
    gain: float = 1.0
    noise_sigma: float = 0.0
    # the camera of a domain other than the default (sim.domain.camera_effects)
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    blur_px: float = 0.0


@dataclass
class Reflection:
    """A bright band over the lower image rows (the sun reflected on the vehicle's bonnet):
    it lies where the sun's bearing, seen from the vehicle, falls, so it moves as the vehicle
    turns and comes and goes over the episode."""

    sun_azimuth: float       # rad, world frame
    gain: float              # peak brightness added, 0-255 scale
    rows: float              # fraction of the image height it covers, from the bottom
    width_px: float          # Gaussian sigma of the band across columns at 160 px width
    period_s: float          # it fades in and out with this period
    phase: float             # rad


@dataclass
class LanePath:
    """A dense lane-centre polyline with per-point bookkeeping.

    ``edge_of[i]`` is the index into ``nodes`` of the edge start (straight pieces) or -1 inside
    a transition; ``node_of[i]`` is the index into ``nodes`` of the transition's node, or -1.
    """

    nodes: list[int]
    pts: np.ndarray        # (N, 2)
    heading: np.ndarray    # (N,) rad
    s: np.ndarray          # (N,) arc length, m
    curvature: np.ndarray  # (N,) 1/m, positive = left
    edge_of: np.ndarray    # (N,) int
    node_of: np.ndarray    # (N,) int

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def index_at(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1))


@dataclass
class World:
    """Everything static about one seed's world (geometry, rasters, obstacle specs)."""

    seed: int
    scenario: str
    size: float
    nodes: np.ndarray                  # (N, 2)
    edges: list[tuple[int, int]]
    adj: dict[int, list[int]]
    road_mask: np.ndarray              # (R, R) bool, drivable road surface
    texture: np.ndarray                # (R, R, 3) uint8 ground texture
    buildings: list[Building]
    obstacles: list[Obstacle]
    pedestrians: list[Pedestrian]
    cars: list[Car]
    appearance: Appearance
    res: float = RES
    # distract_world's: the per-frame reflection band over the lower image (SimEnv draws it)
    reflection: Reflection | None = None
    domain: str = 'default'            # its look (sim.domain.DOMAINS)

    # ---- graph ------------------------------------------------------------------------
    def degree(self, n: int) -> int:
        return len(self.adj[n])

    def kind(self, n: int) -> str:
        """'junction' (>= 3 roads), 'corner', 'straight', 'dead_end' or 'isolated'."""
        deg = self.degree(n)
        if deg >= 3:
            return 'junction'
        if deg == 1:
            return 'dead_end'
        if deg == 0:
            return 'isolated'
        a, b = self.adj[n]
        da = self.nodes[a] - self.nodes[n]
        db = self.nodes[b] - self.nodes[n]
        return 'straight' if abs(da[0] * db[1] - da[1] * db[0]) < 1e-6 else 'corner'

    def trim(self, n: int) -> float:
        return {'junction': JUNCTION_TRIM, 'corner': CORNER_RADIUS, 'straight': 0.0,
                'dead_end': DEADEND_TRIM, 'isolated': 0.0}[self.kind(n)]

    def junctions(self) -> list[int]:
        return [n for n in self.adj if self.degree(n) >= 3]

    def direction(self, a: int, b: int) -> np.ndarray:
        d = self.nodes[b] - self.nodes[a]
        return d / np.linalg.norm(d)

    # ---- rasters -----------------------------------------------------------------------
    def on_road(self, xy: np.ndarray) -> np.ndarray:
        """Boolean: is each world point (..., 2) on the drivable road surface."""
        xy = np.asarray(xy, dtype=np.float64)
        ix = np.floor(xy[..., 0] / self.res).astype(np.int64)
        iy = np.floor(xy[..., 1] / self.res).astype(np.int64)
        n = self.road_mask.shape[0]
        inside = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
        out = np.zeros(ix.shape, dtype=bool)
        out[inside] = self.road_mask[iy[inside], ix[inside]]
        return out

    def edge_query(self, p: np.ndarray) -> tuple[int, float, float]:
        """Nearest road centre segment to ``p``: (edge index, along distance, |offset|)."""
        a = self.nodes[[e[0] for e in self.edges]]
        b = self.nodes[[e[1] for e in self.edges]]
        d = b - a
        length = np.linalg.norm(d, axis=1)
        u = d / length[:, None]
        t = np.clip(((p - a) * u).sum(1), 0, length)
        foot = a + u * t[:, None]
        dist = np.linalg.norm(p - foot, axis=1)
        i = int(np.argmin(dist))
        return i, float(t[i]), float(dist[i])


# --------------------------------------------------------------------------------------------
# lane paths
# --------------------------------------------------------------------------------------------

def _line(p0: np.ndarray, p1: np.ndarray, step: float) -> np.ndarray:
    n = max(int(math.ceil(np.linalg.norm(p1 - p0) / step)), 1)
    t = np.arange(n) / n
    return p0[None, :] + (p1 - p0)[None, :] * t[:, None]


def _arc(c: np.ndarray, r: float, a0: float, sweep: float, step: float) -> np.ndarray:
    n = max(int(math.ceil(abs(sweep) * r / step)), 2)
    t = a0 + sweep * np.arange(n) / n
    return c[None, :] + r * np.stack([np.cos(t), np.sin(t)], axis=1)


def lane_path(world: World, nodes: list[int], offset: float = LANE_W / 2,
              step: float = 0.05) -> LanePath:
    """The lane-centre path (``offset`` right of the road centre) along a node sequence.

    Straight through junctions, quarter arcs for turns and curves, a semicircle U-turn at
    dead ends (or wherever the sequence reverses).
    """
    pieces: list[np.ndarray] = []
    edge_of: list[np.ndarray] = []
    node_of: list[np.ndarray] = []
    curv: list[np.ndarray] = []
    P = world.nodes
    for i in range(len(nodes) - 1):
        a, b = nodes[i], nodes[i + 1]
        d = world.direction(a, b)
        r = np.array([d[1], -d[0]])
        t_a = world.trim(a) if _turns(world, nodes, i) else 0.0
        has_next = i + 2 < len(nodes)
        t_b = world.trim(b) if _turns(world, nodes, i + 1) else 0.0
        p0 = P[a] + d * t_a + r * offset
        p1 = P[b] - d * t_b + r * offset
        seg = _line(p0, p1, step)
        pieces.append(seg)
        edge_of.append(np.full(len(seg), i))
        node_of.append(np.full(len(seg), -1))
        curv.append(np.zeros(len(seg)))
        if not has_next:
            pieces.append(p1[None, :])
            edge_of.append(np.array([i]))
            node_of.append(np.array([-1]))
            curv.append(np.zeros(1))
            break
        c_node = nodes[i + 2]
        d2 = world.direction(b, c_node)
        cross = d[0] * d2[1] - d[1] * d2[0]
        dot = float(d @ d2)
        if dot > 0.5:               # straight on: the next edge starts where this one ends
            continue
        if dot < -0.5:              # U-turn (left, counter-clockwise)
            cen = P[b] - d * world.trim(b)
            a0 = math.atan2(r[1], r[0])
            arc = _arc(cen, offset, a0, math.pi, step)
            k = 1.0 / offset
        else:
            t = world.trim(b)
            cen = P[b] - d * t + d2 * t
            rad = float(np.linalg.norm(p1 - cen))
            a0 = math.atan2(p1[1] - cen[1], p1[0] - cen[0])
            sweep = math.pi / 2 if cross > 0 else -math.pi / 2
            arc = _arc(cen, rad, a0, sweep, step)
            k = (1.0 if cross > 0 else -1.0) / rad
        pieces.append(arc)
        edge_of.append(np.full(len(arc), -1))
        node_of.append(np.full(len(arc), i + 1))
        curv.append(np.full(len(arc), k))
    pts = np.concatenate(pieces)
    diff = np.diff(pts, axis=0)
    seglen = np.linalg.norm(diff, axis=1)
    keep = np.concatenate([[True], seglen > 1e-6])
    pts = pts[keep]
    eo = np.concatenate(edge_of)[keep]
    no = np.concatenate(node_of)[keep]
    cv = np.concatenate(curv)[keep]
    diff = np.diff(pts, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(diff, axis=1))])
    hd = np.arctan2(diff[:, 1], diff[:, 0])
    hd = np.concatenate([hd, hd[-1:]])
    return LanePath(nodes=list(nodes), pts=pts, heading=hd, s=s, curvature=cv,
                    edge_of=eo.astype(np.int64), node_of=no.astype(np.int64))


def _turns(world: World, nodes: list[int], i: int) -> bool:
    """Does the sequence change direction (or stop) at ``nodes[i]``?"""
    if i <= 0 or i >= len(nodes) - 1:
        return True
    d1 = world.direction(nodes[i - 1], nodes[i])
    d2 = world.direction(nodes[i], nodes[i + 1])
    return float(d1 @ d2) < 0.5 or world.kind(nodes[i]) == 'corner'


def turn_of(world: World, a: int, b: int, c: int) -> int:
    """Command index at node ``b`` going a->b->c: 0 turn_left, 1 go_forward, 2 turn_right."""
    d1 = world.direction(a, b)
    d2 = world.direction(b, c)
    cross = d1[0] * d2[1] - d1[1] * d2[0]
    if float(d1 @ d2) > 0.5 or float(d1 @ d2) < -0.5:
        return 1
    return 0 if cross > 0 else 2


def random_walk(world: World, rng: np.random.Generator, a: int, b: int, n_edges: int,
                avoid_dead_ends: bool = True) -> list[int]:
    """Node sequence a, b, ... of ``n_edges`` edges, no U-turns except at dead ends."""
    seq = [a, b]
    while len(seq) < n_edges + 1:
        prev, cur = seq[-2], seq[-1]
        exits = [n for n in world.adj[cur] if n != prev]
        if avoid_dead_ends:
            good = [n for n in exits if world.degree(n) > 1]
            exits = good or exits
        if not exits:
            exits = [prev]
        seq.append(int(exits[int(rng.integers(len(exits)))]))
    return seq


def plan_route(world: World, rng: np.random.Generator, min_junctions: int = 3
               ) -> list[int]:
    """A route visiting >= ``min_junctions`` junction passages, never into a dead end."""
    all_edges = [(a, b) for a, b in world.edges] + [(b, a) for a, b in world.edges]
    for allow_dead_ends in (False, True):   # U-turns at dead ends only if nothing else works
        dir_edges = [(a, b) for a, b in all_edges
                     if allow_dead_ends or (world.degree(a) > 1 and world.degree(b) > 1)]
        for _ in range(200):
            a, b = dir_edges[int(rng.integers(len(dir_edges)))]
            seq = [a, b]
            passes = 0
            while len(seq) < 40:
                prev, cur = seq[-2], seq[-1]
                if world.degree(cur) >= 3:
                    passes += 1
                    if passes > min_junctions:
                        break
                exits = [n for n in world.adj[cur]
                         if n != prev and (allow_dead_ends or world.degree(n) > 1)]
                if not exits and allow_dead_ends:
                    exits = [prev]
                if not exits:
                    break
                seq.append(int(exits[int(rng.integers(len(exits)))]))
            if passes > min_junctions:
                return seq
    raise RuntimeError(f'world {world.seed}: no route with {min_junctions} junctions')


def shortest_route(world: World, prev: int, cur: int, goal_a: int, goal_b: int
                   ) -> list[int] | None:
    """BFS over directed edges (no U-turns except at dead ends) from prev->cur to goal_a->goal_b.

    Returns the node sequence ``[prev, cur, ..., goal_a, goal_b]`` or None.
    """
    from collections import deque
    start = (prev, cur)
    parent: dict = {start: None}
    q = deque([start])
    while q:
        st = q.popleft()
        if st == (goal_a, goal_b):
            seq = [st[1]]
            while st is not None:
                seq.append(st[0])
                st = parent[st]
            return list(reversed(seq))
        p, c = st
        exits = [n for n in world.adj[c] if n != p] or [p]
        for n in exits:
            ns = (c, n)
            if ns not in parent:
                parent[ns] = st
                q.append(ns)
    return None


# --------------------------------------------------------------------------------------------
# generation
# --------------------------------------------------------------------------------------------

def _pick_graph(rng: np.random.Generator) -> tuple[list[tuple[int, int]], dict[int, list[int]]]:
    idx = {(i, j): i * GRID + j for i in range(GRID) for j in range(GRID)}
    cand = []
    for i in range(GRID):
        for j in range(GRID):
            if i + 1 < GRID:
                cand.append((idx[(i, j)], idx[(i + 1, j)]))
            if j + 1 < GRID:
                cand.append((idx[(i, j)], idx[(i, j + 1)]))
    for _ in range(500):
        order = rng.permutation(len(cand))
        parent = list(range(GRID * GRID))

        def find(x, parent=parent):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        chosen = []
        rest = []
        for k in order:
            a, b = cand[k]
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[ra] = rb
                chosen.append(cand[k])
            else:
                rest.append(cand[k])
        for e in rest:
            if rng.random() < 0.55:
                chosen.append(e)
        adj: dict[int, list[int]] = {n: [] for n in range(GRID * GRID)}
        for a, b in chosen:
            adj[a].append(b)
            adj[b].append(a)
        n_junction = sum(1 for n in adj if len(adj[n]) >= 3)
        if n_junction >= 3:
            return sorted(chosen), adj
    raise RuntimeError('no graph')


def _rand_color(rng, lo=0.1, hi=0.9):
    c = rng.uniform(lo, hi, 3)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def make_world(seed: int, scenario: str = 'simple', randomize: bool = True,
               domain: str = 'default') -> World:
    """Generate the world of ``seed``: the same seed always gives the same world.
    ``domain`` (sim.domain.DOMAINS) other than default repaints the same world's look
    (``apply_domain``): its geometry, obstacles and routes stay the seed's."""
    if scenario not in SCENARIOS:
        raise ValueError(f'scenario must be one of {SCENARIOS}, got {scenario!r}')
    from multicam_drive.sim.domain import get_domain

    look = get_domain(domain)
    rng = np.random.default_rng([int(seed), 0 if scenario == 'simple' else 1])
    size = 2 * MARGIN + (GRID - 1) * SPACING
    jx = rng.uniform(-1.5, 1.5, GRID) if randomize else np.zeros(GRID)
    jy = rng.uniform(-1.5, 1.5, GRID) if randomize else np.zeros(GRID)
    nodes = np.array([[MARGIN + j * SPACING + jx[j], MARGIN + i * SPACING + jy[i]]
                      for i in range(GRID) for j in range(GRID)])
    edges, adj = _pick_graph(rng)
    world = World(seed=seed, scenario=scenario, size=size, nodes=nodes, edges=edges, adj=adj,
                  road_mask=np.zeros((1, 1), bool), texture=np.zeros((1, 1, 3), np.uint8),
                  buildings=[], obstacles=[], pedestrians=[], cars=[],
                  appearance=Appearance())
    _draw_rasters(world, rng, randomize)
    _place_buildings(world, rng, randomize)
    _place_obstacles(world, rng, scenario, randomize)
    if randomize:
        az = rng.uniform(0, 2 * math.pi)
        el = rng.uniform(0.5, 1.3)
        world.appearance = Appearance(
            light_dir=(float(math.cos(az) * math.cos(el)), float(math.sin(az) * math.cos(el)),
                       float(-math.sin(el))),
            light_diffuse=float(rng.uniform(0.35, 0.7)), ambient=float(rng.uniform(0.2, 0.45)),
            headlight=float(rng.uniform(0.05, 0.25)), gain=float(rng.uniform(0.8, 1.2)),
            noise_sigma=float(rng.uniform(0.0, 6.0)))
    if look.name != 'default':
        apply_domain(world, look, randomize)
    return world


def _px(world: World, xy) -> tuple[int, int]:
    return int(round(xy[0] / world.res)), int(round(xy[1] / world.res))


def _road_shape(world: World, canvas: np.ndarray, half: float, value) -> None:
    """Fill the road surface widened to ``half`` (centre line +- half) onto ``canvas``."""
    P = world.nodes
    res = world.res
    for a, b in world.edges:
        d = world.direction(a, b)
        ta = CORNER_RADIUS if world.kind(a) == 'corner' else 0.0
        tb = CORNER_RADIUS if world.kind(b) == 'corner' else 0.0
        ea = DEADEND_CAP if world.kind(a) == 'dead_end' else 0.0
        eb = DEADEND_CAP if world.kind(b) == 'dead_end' else 0.0
        if world.kind(a) == 'junction':
            ea = 0.0
        p0 = P[a] + d * (ta - ea)
        p1 = P[b] - d * (tb - eb)
        r = np.array([d[1], -d[0]])
        extra = 0.0 if (world.kind(a) == 'corner') else half
        extra_b = 0.0 if (world.kind(b) == 'corner') else half
        if world.kind(a) == 'dead_end':
            extra = 0.0
        if world.kind(b) == 'dead_end':
            extra_b = 0.0
        q0 = p0 - d * extra
        q1 = p1 + d * extra_b
        poly = np.array([q0 + r * half, q1 + r * half, q1 - r * half, q0 - r * half]) / res
        cv2.fillPoly(canvas, [np.round(poly).astype(np.int32)], value)
    for cen, base in _corner_arcs(world, P):
        rin, rout = CORNER_RADIUS - half, CORNER_RADIUS + half
        # annulus sector facing the node
        ang = base + np.linspace(-math.pi / 4, math.pi / 4, 181)
        outer = cen + rout * np.stack([np.cos(ang), np.sin(ang)], 1)
        inner = cen + max(rin, 0.0) * np.stack([np.cos(ang[::-1]), np.sin(ang[::-1])], 1)
        poly = np.concatenate([outer, inner]) / res
        cv2.fillPoly(canvas, [np.round(poly).astype(np.int32)], value)


def _corner_arcs(world: World, P):
    """For each corner node: the centre of its CORNER_RADIUS arc and the bearing (rad) from
    that centre toward the node, the middle of the 90-degree sector the road follows."""
    for n in world.adj:
        if world.kind(n) != 'corner':
            continue
        a, b = world.adj[n]
        d1 = world.direction(n, a)
        d2 = world.direction(n, b)
        to_node = -(d1 + d2)
        yield P[n] + (d1 + d2) * CORNER_RADIUS, math.atan2(to_node[1], to_node[0])


def _draw_rasters(world: World, rng: np.random.Generator, randomize: bool) -> None:
    n = int(round(world.size / world.res))
    road = np.zeros((n, n), np.uint8)
    _road_shape(world, road, ROAD_HALF, 1)
    kerb = np.zeros((n, n), np.uint8)
    _road_shape(world, kerb, ROAD_HALF + KERB_W, 1)
    walk = np.zeros((n, n), np.uint8)
    _road_shape(world, walk, ROAD_HALF + KERB_W + SIDEWALK_W, 1)
    world.road_mask = road.astype(bool)

    def col(base, jitter, tint=0.25):
        c = np.array(base, dtype=np.float64)
        if randomize:   # brightness jitter plus a smaller colour tint
            c = c + rng.uniform(-jitter, jitter) + rng.uniform(-tint, tint, 3) * jitter
        return np.clip(c, 0, 255)

    grass = col((70, 110, 50), 30, 0.6)
    asphalt = col((80, 80, 84), 25)
    kerbc = col((175, 175, 170), 25)
    walkc = col((150, 140, 125), 30)
    mark = col((235, 235, 225), 15)
    tex = np.empty((n, n, 3), np.float64)
    tex[:] = grass
    tex[walk.astype(bool)] = walkc
    tex[kerb.astype(bool)] = kerbc
    tex[world.road_mask] = asphalt
    # lane markings: dashed centre lines on the straight parts, solid on curves
    marks = _centre_marks(world, 0.1, 0.8, 1.6)
    tex[marks.astype(bool) & world.road_mask] = mark
    if randomize:
        amp = rng.uniform(4, 14)
        small = rng.normal(0, amp, (n // 8, n // 8, 1))
        big = cv2.resize(small, (n, n), interpolation=cv2.INTER_LINEAR)[..., None]
        tex = tex + big + rng.normal(0, amp * 0.5, (n, n, 1))
    world.texture = np.clip(tex, 0, 255).astype(np.uint8)


def _centre_marks(world: World, width_m: float, dash_m: float | None, step_m: float
                  ) -> np.ndarray:
    """(R, R) uint8 mask of the centre-line marking: along each edge dashes of ``dash_m``
    every ``step_m`` (None: one solid line), solid arcs round the corners; not inside a
    junction box."""
    n = int(round(world.size / world.res))
    marks = np.zeros((n, n), np.uint8)
    P = world.nodes
    w_px = max(int(round(width_m / world.res)), 1)
    for a, b in world.edges:
        d = world.direction(a, b)
        ta = world.trim(a) + (0.3 if world.kind(a) == 'junction' else 0.0)
        tb = world.trim(b) + (0.3 if world.kind(b) == 'junction' else 0.0)
        if world.kind(a) == 'dead_end':
            ta = 0.0
        if world.kind(b) == 'dead_end':
            tb = 0.0
        length = float(np.linalg.norm(P[b] - P[a])) - ta - tb
        s = 0.0
        while s < length:
            e = length if dash_m is None else min(s + dash_m, length)
            p0 = P[a] + d * (ta + s)
            p1 = P[a] + d * (ta + e)
            cv2.line(marks, _px(world, p0), _px(world, p1), 1, w_px)
            s = length if dash_m is None else s + step_m
    for cen, base_rad in _corner_arcs(world, P):
        base = math.degrees(base_rad)
        c = _px(world, cen)
        rr = int(round(CORNER_RADIUS / world.res))
        cv2.ellipse(marks, c, (rr, rr), 0, base - 45, base + 45, 1, w_px)
    return marks


def apply_domain(world: World, look, randomize: bool = True) -> World:
    """Repaint ``world`` in place with the look ``look`` (a sim.domain.Domain) and return
    it: the ground texture from the domain's palette (alternating kerb stones, its centre
    line, its grain) and the lighting and camera drawn from its ranges, on the world's own
    stream ``[seed, scenario, 195]`` (make_world's draws, and so the geometry, obstacles and
    routes, are the seed's). ``randomize=False``: the ranges' middles, no jitter or grain."""
    rng = np.random.default_rng([int(world.seed), 0 if world.scenario == 'simple' else 1,
                                 195])
    n = world.texture.shape[0]
    kerb = np.zeros((n, n), np.uint8)
    _road_shape(world, kerb, ROAD_HALF + KERB_W, 1)
    walk = np.zeros((n, n), np.uint8)
    _road_shape(world, walk, ROAD_HALF + KERB_W + SIDEWALK_W, 1)
    road = world.road_mask

    def col(base):
        c = np.array(base, dtype=np.float64)
        if randomize:
            c = c + rng.uniform(-look.jitter, look.jitter) \
                + rng.uniform(-0.25, 0.25, 3) * look.jitter
        return np.clip(c, 0, 255)

    def draw(lo_hi):
        return float(rng.uniform(*lo_hi)) if randomize else 0.5 * (lo_hi[0] + lo_hi[1])

    tex = np.empty((n, n, 3), np.float64)
    tex[:] = col(look.grass)
    tex[walk.astype(bool)] = col(look.sidewalk)
    stones = kerb.astype(bool) & ~road
    tex[stones] = col(look.kerb)
    if look.kerb_alt is not None:
        iy, ix = np.nonzero(stones)
        k = max(int(round(look.kerb_stone_m / world.res)), 1)
        alt = ((ix + iy) // k) % 2 == 1
        tex[iy[alt], ix[alt]] = col(look.kerb_alt)
    tex[road] = col(look.asphalt)
    marks = _centre_marks(world, look.marking_w_m, look.dash_m,
                          (look.dash_m or 0.0) + look.gap_m)
    tex[marks.astype(bool) & road] = col(look.marking)
    if randomize:
        amp = draw(look.grain)
        small = rng.normal(0, amp, (n // 8, n // 8, 1))
        big = cv2.resize(small, (n, n), interpolation=cv2.INTER_LINEAR)[..., None]
        tex = tex + big + rng.normal(0, amp * look.grain_fine, (n, n, 1))
    world.texture = np.clip(tex, 0, 255).astype(np.uint8)
    az = float(rng.uniform(0, 2 * math.pi)) if randomize else 0.7
    el = draw(look.elevation)
    world.appearance = Appearance(
        light_dir=(math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), -math.sin(el)),
        light_diffuse=draw(look.diffuse), ambient=draw(look.ambient),
        headlight=draw(look.headlight), gain=draw(look.gain), noise_sigma=draw(look.noise),
        tint=tuple(draw(t) for t in look.tint), blur_px=draw(look.blur_px))
    world.domain = look.name
    return world


def _place_buildings(world: World, rng: np.random.Generator, randomize: bool) -> None:
    free = (~world.road_mask).astype(np.uint8)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 5) * world.res
    need = KERB_W + SIDEWALK_W + 0.4
    occ = np.zeros_like(free)
    tries = 160
    for _ in range(tries):
        hx, hy = rng.uniform(1.0, 3.0, 2)
        hz = rng.uniform(1.0, 3.5)
        x, y = rng.uniform(0.5, world.size - 0.5, 2)
        x0, x1 = int((x - hx) / world.res), int((x + hx) / world.res)
        y0, y1 = int((y - hy) / world.res), int((y + hy) / world.res)
        n = dist.shape[0]
        if x0 < 0 or y0 < 0 or x1 >= n or y1 >= n:
            continue
        if dist[y0:y1, x0:x1].min() < need or occ[y0:y1, x0:x1].any():
            continue
        occ[max(y0 - 6, 0):y1 + 6, max(x0 - 6, 0):x1 + 6] = 1
        g = rng.uniform(0.35, 0.8) if randomize else 0.6
        rgba = _rand_color(rng, 0.25, 0.85) if randomize else (g, g * 0.9, g * 0.8, 1.0)
        world.buildings.append(Building(float(x), float(y), float(hx), float(hy), float(hz),
                                        rgba))


def _sample_on_edge(world: World, rng: np.random.Generator, margin: float):
    """A random edge and an arc length on it at least ``margin`` past both junction areas:
    (edge, start point, direction, right normal, s), or None when the edge is too short."""
    e = int(rng.integers(len(world.edges)))
    a, b = world.edges[e]
    p_a, d, r, length = _edge_frame(world, e)
    lo = world.trim(a) + margin
    hi = length - world.trim(b) - margin
    if hi <= lo:
        return None
    return e, p_a, d, r, float(rng.uniform(lo, hi))


def _edge_frame(world: World, e: int):
    a, b = world.edges[e]
    d = world.direction(a, b)
    r = np.array([d[1], -d[0]])
    return world.nodes[a], d, r, float(np.linalg.norm(world.nodes[b] - world.nodes[a]))


def _place_static(world: World, rng: np.random.Generator, n_static: int, complex_: bool,
                  randomize: bool, placed: list[np.ndarray], min_gap: float = 5.5) -> None:
    """Place static obstacles on random edges until ``world`` holds ``n_static`` of them (200
    tries), each at least ``min_gap`` m from every point in ``placed`` (extended in place)."""
    kinds = ('barricade', 'box', 'cone', 'parked_car') if complex_ else \
        ('box', 'cone', 'barricade', 'parked_car')
    for _ in range(200):
        if len(world.obstacles) >= n_static:
            break
        picked = _sample_on_edge(world, rng, 3.2)
        if picked is None:
            continue
        e, p_a, d, r, s = picked
        kind = kinds[int(rng.integers(len(kinds)))] if not complex_ else \
            ('barricade' if rng.random() < 0.5 else kinds[int(rng.integers(1, 4))])
        side = 1.0 if rng.random() < 0.5 else -1.0      # which lane (+1: the a->b lane)
        ob = make_obstacle(rng, kind, complex_, randomize)
        # lateral extent into the lane from its kerb
        lat_half = ob.half[1] if abs(math.sin(ob.yaw)) < 0.5 else ob.half[0]
        kerb_side = complex_ or kind == 'parked_car' or rng.random() < 0.5
        if kerb_side:
            lat_from_centre = ROAD_HALF - 0.05 - lat_half       # inward from the kerb
        else:
            lat_from_centre = LANE_W / 2
        pos = p_a + d * s + r * side * lat_from_centre
        if any(np.linalg.norm(pos - q) < min_gap for q in placed):
            continue
        placed.append(pos)
        ob.x, ob.y = float(pos[0]), float(pos[1])
        ob.yaw = float(math.atan2(d[1], d[0]) + ob.yaw)
        ob.edge = e
        world.obstacles.append(ob)


def _place_obstacles(world: World, rng: np.random.Generator, scenario: str,
                     randomize: bool) -> None:
    complex_ = scenario == 'complex'
    n_static = int(rng.integers(4, 7)) if complex_ else int(rng.integers(6, 10))
    placed: list[np.ndarray] = []
    _place_static(world, rng, n_static, complex_, randomize, placed)
    if not complex_:
        return
    # pedestrians crossing roads
    n_ped = int(rng.integers(3, 6))
    for _ in range(100):
        if len(world.pedestrians) >= n_ped:
            break
        picked = _sample_on_edge(world, rng, 1.5)
        if picked is None:
            continue
        e, p_a, d, r, s = picked
        c = p_a + d * s
        if any(np.linalg.norm(c - q) < 3.5 for q in placed):
            continue
        placed.append(c)
        half = ROAD_HALF + KERB_W + 0.5
        world.pedestrians.append(Pedestrian(
            a=c + r * half, b=c - r * half, speed=float(rng.uniform(0.7, 1.2)),
            pause=float(rng.uniform(1.0, 5.0)), phase=float(rng.uniform(0, 20)),
            height=float(rng.uniform(1.2, 1.75)), radius=float(rng.uniform(0.14, 0.2)),
            rgba=_rand_color(rng)))
    # cars driving their lane
    n_car = int(rng.integers(2, 4))
    dir_edges = [(a, b) for a, b in world.edges] + [(b, a) for a, b in world.edges]
    for _k in range(n_car):
        a, b = dir_edges[int(rng.integers(len(dir_edges)))]
        seq = random_walk(world, rng, a, b, 60, avoid_dead_ends=False)
        world.cars.append(Car(nodes=seq, speed=float(rng.uniform(0.45, 0.75)),
                              s0=float(rng.uniform(0, 3)), half=(0.45, 0.25),
                              height=float(rng.uniform(0.3, 0.45)), rgba=_rand_color(rng)))


def make_obstacle(rng: np.random.Generator, kind: str, complex_: bool,
                  randomize: bool) -> Obstacle:
    """A static obstacle of ``kind`` (OBSTACLE_KINDS or 'pedestrian', a person standing still)
    at the origin; the caller places it (x, y) and adds the road heading to its yaw."""
    u = (lambda lo, hi: float(rng.uniform(lo, hi))) if randomize else \
        (lambda lo, hi: (lo + hi) / 2)
    col = _rand_color(rng) if randomize else (0.7, 0.4, 0.2, 1.0)
    if kind == 'box':
        hx, hy, h = u(0.15, 0.3), u(0.15, 0.3), u(0.25, 0.6)
        if complex_:
            hy = min(hy, 0.2)
        parts = [('box', (hx, hy, h / 2), (0, 0, h / 2), col)]
        return Obstacle(kind, 0, 0, 0.0, (hx, hy), h, col, parts=parts)
    if kind == 'cone':
        r, h = u(0.1, 0.16), u(0.35, 0.55)
        orange = (0.95, 0.4, 0.05, 1.0) if not randomize else \
            (float(rng.uniform(0.8, 1)), float(rng.uniform(0.25, 0.55)), 0.05, 1.0)
        parts = [('cylinder', (r, h * 0.3, 0), (0, 0, h * 0.3), orange),
                 ('cylinder', (r * 0.6, h * 0.2, 0), (0, 0, h * 0.8), (0.95, 0.95, 0.95, 1)),
                 ('box', (r * 1.3, r * 1.3, 0.02), (0, 0, 0.02), orange)]
        return Obstacle(kind, 0, 0, 0.0, (r * 1.3, r * 1.3), h, orange, parts=parts)
    if kind == 'barricade':
        length = u(0.6, 1.0)
        h = u(0.5, 0.8)
        across = not complex_ and rng.random() < 0.5
        yaw = math.pi / 2 if across else 0.0
        red = (0.85, 0.1, 0.1, 1.0)
        white = (0.95, 0.95, 0.95, 1.0)
        parts = [('box', (length / 2, 0.06, 0.08), (0, 0, h - 0.08), red),
                 ('box', (length / 2, 0.06, 0.06), (0, 0, h - 0.3), white),
                 ('box', (0.05, 0.08, (h - 0.1) / 2), (length / 2 - 0.05, 0, (h - 0.1) / 2),
                  col),
                 ('box', (0.05, 0.08, (h - 0.1) / 2), (-length / 2 + 0.05, 0, (h - 0.1) / 2),
                  col)]
        return Obstacle(kind, 0, 0, yaw, (length / 2, 0.08), h, red, parts=parts)
    if kind == 'pedestrian':
        r, height = u(0.14, 0.2), u(1.2, 1.75)
        hb = (height - 0.25) / 2
        parts = [('capsule', (r, max(hb - r, 0.05), 0), (0, 0, hb), col),
                 ('sphere', (0.11, 0, 0), (0, 0, height - 0.11), (0.85, 0.7, 0.55, 1.0))]
        return Obstacle(kind, 0, 0, 0.0, (r, r), height, col, parts=parts)
    if kind != 'parked_car':
        raise ValueError(f"obstacle kind must be one of {OBSTACLE_KINDS} or 'pedestrian', "
                         f'got {kind!r}')
    hl, hw, h = u(0.4, 0.5), u(0.2, 0.25), u(0.3, 0.4)
    parts = [('box', (hl, hw, h * 0.35), (0, 0, h * 0.35 + 0.06), col),
             ('box', (hl * 0.55, hw * 0.9, h * 0.25), (-hl * 0.1, 0, h * 0.7 + 0.06),
              (0.2, 0.25, 0.3, 1.0))]
    return Obstacle('parked_car', 0, 0, 0.0, (hl, hw), h, col, parts=parts)


def obstacle_corners(ob: Obstacle) -> np.ndarray:
    """The four footprint corners of a static obstacle, world xy (4, 2)."""
    c, s = math.cos(ob.yaw), math.sin(ob.yaw)
    hx, hy = ob.half
    loc = np.array([[hx, hy], [hx, -hy], [-hx, -hy], [-hx, hy]])
    rot = np.array([[c, -s], [s, c]])
    return loc @ rot.T + np.array([ob.x, ob.y])


def road_colour(world: World) -> np.ndarray:
    """The median colour of ``world``'s road surface texture, RGB in [0, 1] (3,)."""
    return np.median(world.texture[world.road_mask], axis=0) / 255.0


def harden_world(world: World, rng: np.random.Generator, extra_obstacles: int = 0,
                 road_coloured: float = 0.0, min_gap: float = 3.0) -> World:
    """Make a training world harder for perception, in place (the data generator's option; the
    benchmark worlds are never hardened): add up to ``extra_obstacles`` static obstacles, each
    ``min_gap`` m from the others (make_world keeps 5.5 m), then give each static obstacle and
    moving car, with probability ``road_coloured``, a colour close to the world's asphalt
    (``road_colour`` plus a brightness and per-channel jitter of +-0.1): obstacles that only
    their shape and shading tell apart from the road. Parts drawn in another colour (windows,
    barricade bars, cone stripes) keep theirs. Returns ``world``."""
    if extra_obstacles < 0:
        raise ValueError(f'extra_obstacles must be >= 0, got {extra_obstacles!r}')
    if not 0.0 <= road_coloured <= 1.0:
        raise ValueError(f'road_coloured must be in [0, 1], got {road_coloured!r}')
    if extra_obstacles:
        placed = [np.array([o.x, o.y]) for o in world.obstacles] + \
            [(p.a + p.b) / 2 for p in world.pedestrians]
        _place_static(world, rng, len(world.obstacles) + extra_obstacles,
                      world.scenario == 'complex', True, placed, min_gap)
    if road_coloured > 0:
        base = road_colour(world)

        def near_road():
            c = np.clip(base + rng.uniform(-0.1, 0.1) + rng.uniform(-0.1, 0.1, 3), 0.02, 1.0)
            return (float(c[0]), float(c[1]), float(c[2]), 1.0)

        for ob in world.obstacles:
            if rng.random() < road_coloured:
                old, ob.rgba = ob.rgba, near_road()
                ob.parts = [(t, size, pos, ob.rgba if col == old else col)
                            for t, size, pos, col in ob.parts]
        for car in world.cars:
            if rng.random() < road_coloured:
                car.rgba = near_road()
    return world


PASSING_CARS = 2        # distract_world's cars on the opposite lane, per episode


def distractor_rng(seed: int) -> np.random.Generator:
    """The stream distract_world draws a seed's distractors from (the data generator and the
    simulator use it, so one seed has one set of distractors everywhere)."""
    return np.random.default_rng([int(seed), 96])


def distract_world(world: World, rng: np.random.Generator) -> World:
    """Add the distractors of the lane-keeping tests to ``world``, in place, and return it.

    Things a lane follower must not follow, which leave the labels as they are (the road
    mask, the centre-line marking, ``lane_u``): on the asphalt, extra lane-like lines (stray
    dashed or solid lines parallel to the road in either lane, and diagonal ones across it),
    bright solid edge lines along the kerbs, dark shadows across road and sidewalk, and
    lighter or darker road patches (repairs, stains) inside one lane, so the centre marking
    stays visible; PASSING_CARS cars that SimEnv puts on the opposite lane of each episode's
    route, coming toward the ego (real obstacles: ``bottom`` and the collisions count them);
    and a bright reflection band over the lower image (``Reflection``, drawn per frame).
    ``make_world(seed)`` is not touched: the benchmark's worlds stay as they are."""
    n = world.texture.shape[0]
    tex = world.texture.astype(np.float64)
    road = world.road_mask
    lines = np.zeros((n, n), np.float32)        # brightness of the painted extra lines
    patch = np.zeros((n, n), np.float32)        # added asphalt brightness, +-
    shade = np.zeros((n, n), np.float32)        # darkening fraction before blurring

    def pt(p_a, d, r, along, lat):
        q = p_a + d * along + r * lat
        return _px(world, q)

    edges = list(range(len(world.edges)))
    for e in edges:
        a, b = world.edges[e]
        p_a, d, r, length = _edge_frame(world, e)
        lo, hi = world.trim(a), length - world.trim(b)
        if hi - lo < 2.0:
            continue
        # extra lane-like lines
        for _ in range(int(rng.integers(1, 3))):
            span = float(rng.uniform(3.0, 9.0))
            s0 = float(rng.uniform(lo, max(hi - span, lo + 0.1)))
            s1 = min(s0 + span, hi)
            width = max(int(round(float(rng.uniform(0.07, 0.12)) / world.res)), 1)
            value = float(rng.uniform(190, 245))
            if rng.random() < 0.3:               # diagonal, across the lanes
                l0, l1 = rng.uniform(-ROAD_HALF + 0.1, ROAD_HALF - 0.1, 2)
            else:                                # parallel, inside one lane
                side = 1.0 if rng.random() < 0.5 else -1.0
                l0 = l1 = side * float(rng.uniform(0.3, ROAD_HALF - 0.15))
            dashed = rng.random() < 0.5
            step = 1.6 if dashed else span
            dash = 0.8 if dashed else span
            t = s0
            while t < s1:
                t1 = min(t + dash, s1)
                f0, f1 = (t - s0) / span, (t1 - s0) / span
                cv2.line(lines, pt(p_a, d, r, t, l0 + (l1 - l0) * f0),
                         pt(p_a, d, r, t1, l0 + (l1 - l0) * f1), value, width)
                t += step
        # bright road edges
        for side in (1.0, -1.0):
            if rng.random() < 0.45:
                width = max(int(round(0.1 / world.res)), 1)
                lat = side * (ROAD_HALF - 0.08)
                cv2.line(lines, pt(p_a, d, r, lo, lat), pt(p_a, d, r, hi, lat),
                         float(rng.uniform(200, 250)), width)
        # patches inside one lane
        for _ in range(int(rng.integers(0, 3))):
            side = 1.0 if rng.random() < 0.5 else -1.0
            along = float(rng.uniform(lo, hi))
            ln = float(rng.uniform(0.6, 2.5))
            l0 = side * float(rng.uniform(0.15, 0.5))
            l1 = side * float(rng.uniform(0.7, ROAD_HALF - 0.05))
            poly = np.array([pt(p_a, d, r, along, l0), pt(p_a, d, r, along + ln, l0),
                             pt(p_a, d, r, along + ln, l1), pt(p_a, d, r, along, l1)])
            cv2.fillPoly(patch, [poly.astype(np.int32)],
                         float(rng.choice([-1.0, 1.0]) * rng.uniform(25, 60)))
        # shadows across road and sidewalk
        for _ in range(int(rng.integers(0, 3))):
            along = float(rng.uniform(lo, hi))
            c = p_a + d * along + r * float(rng.uniform(-ROAD_HALF, ROAD_HALF))
            half = (float(rng.uniform(0.4, 2.0)), float(rng.uniform(0.3, 1.2)))
            ang = float(rng.uniform(0, 180))
            box = cv2.boxPoints(((c[0] / world.res, c[1] / world.res),
                                 (2 * half[0] / world.res, 2 * half[1] / world.res), ang))
            cv2.fillPoly(shade, [np.round(box).astype(np.int32)],
                         float(rng.uniform(0.35, 0.6)))
    shade = cv2.GaussianBlur(shade, (0, 0), 0.15 / world.res)
    on = (lines > 0) & road
    tex[on] = lines[on, None] * np.array([1.0, 1.0, 0.95])
    tex[road] += patch[road, None]
    tex *= (1.0 - shade)[..., None]
    world.texture = np.clip(tex, 0, 255).astype(np.uint8)
    for _ in range(PASSING_CARS):
        world.cars.append(Car(nodes=list(world.edges[0]), speed=float(rng.uniform(0.6, 1.0)),
                              s0=0.0, half=(0.45, 0.25),
                              height=float(rng.uniform(0.3, 0.45)), rgba=_rand_color(rng),
                              passing=True))
    lx, ly, _ = world.appearance.light_dir
    world.reflection = Reflection(
        sun_azimuth=float(math.atan2(-ly, -lx)), gain=float(rng.uniform(70, 130)),
        rows=float(rng.uniform(0.12, 0.3)), width_px=float(rng.uniform(10, 30)),
        period_s=float(rng.uniform(8, 20)), phase=float(rng.uniform(0, 2 * math.pi)))
    return world


def avoidance_offsets(path: LanePath, obstacles: list[Obstacle], half_w: float,
                      margin: float = 0.2, ramp: float = 2.2) -> np.ndarray:
    """Left lateral offsets (N,) that make a body of half width ``half_w`` pass every static
    obstacle on its left with ``margin``; cosine ramps of ``ramp`` metres before and after."""
    n = len(path.s)
    off = np.zeros(n)
    left = np.stack([-np.sin(path.heading), np.cos(path.heading)], axis=1)
    for ob in obstacles:
        centre = np.array([ob.x, ob.y])
        dist = np.linalg.norm(path.pts - centre, axis=1)
        near = np.nonzero(dist < 3.0)[0]
        if len(near) == 0:
            continue
        runs = np.split(near, np.nonzero(np.diff(near) > 1)[0] + 1)
        corners = obstacle_corners(ob)
        for run in runs:
            if (path.edge_of[run] < 0).all():
                continue
            seg = path.pts[run]
            lats, ss = [], []
            for q in corners:
                j = int(np.argmin(np.linalg.norm(seg - q, axis=1)))
                k = run[j]
                lats.append(float((q - path.pts[k]) @ left[k]))
                ss.append(float(path.s[k]))
            lo, hi = min(lats), max(lats)
            if hi < -(half_w + margin) or lo > half_w + margin:
                continue
            need = hi + half_w + margin
            s0, s1 = min(ss) - 0.3, max(ss) + 0.3
            w = np.zeros(n)
            w[(path.s >= s0) & (path.s <= s1)] = 1.0
            pre = (path.s < s0) & (path.s > s0 - ramp)
            w[pre] = 0.5 - 0.5 * np.cos(math.pi * (path.s[pre] - (s0 - ramp)) / ramp)
            post = (path.s > s1) & (path.s < s1 + ramp)
            w[post] = 0.5 + 0.5 * np.cos(math.pi * (path.s[post] - s1) / ramp)
            off = np.maximum(off, need * w)
    return off


def offset_points(path: LanePath, off: np.ndarray) -> np.ndarray:
    """Path points shifted left by ``off`` (N,)."""
    left = np.stack([-np.sin(path.heading), np.cos(path.heading)], axis=1)
    return path.pts + left * off[:, None]


@dataclass
class AvoidCourse:
    """The avoid task's setup: one obstacle on the lane centre of a straight lane stretch."""

    nodes: list[int]            # the lane path's node sequence (one directed edge)
    obstacle: Obstacle
    distance: float             # m, free gap from the robot's front to the obstacle at the start
    start_s: float              # arc lengths along lane_path(world, nodes): robot centre start,
    near_s: float               # the obstacle's near and far side,
    far_s: float
    pass_s: float               # and where the robot centre has passed (far side + AVOID_PASS_M)


def avoid_course(world: World, kind: str, distance: float, randomize: bool = True,
                 distance_range: tuple[float, float] = AVOID_DISTANCE_RANGE
                 ) -> tuple[World, AvoidCourse]:
    """The avoid task of ``world``'s seed: a copy of the world without cars, pedestrians and
    static obstacles near the course, plus ONE obstacle of ``kind`` (AVOID_KINDS) on the lane
    centre of a straight stretch, its near side ``distance`` m (AVOID_DISTANCE_RANGE) ahead of
    the robot's front. The stretch depends on the seed (and ``distance_range``: the avoidance
    demonstrations of the data generator start further back) only, the obstacle's shape on
    the seed and kind: the same seed gives the same course."""
    if kind not in AVOID_KINDS:
        raise ValueError(f'obstacle_kind must be one of {AVOID_KINDS}, got {kind!r}')
    lo, hi = distance_range
    if not lo <= float(distance) <= hi:
        raise ValueError(f'obstacle_distance must be in [{lo}, {hi}] m, got {distance!r}')
    key = [int(world.seed), SCENARIOS.index(world.scenario)]
    # the longest obstacle extent along the lane is 1 m: one stretch for every kind/distance
    need = AVOID_START_S + EGO_HALF_L + hi + 1.0 + AVOID_PASS_M + 1.0
    cands = [(p, q) for a, b in world.edges for p, q in ((a, b), (b, a))
             if lane_path(world, [p, q]).length >= need]
    if not cands:
        raise ValueError(f'world {world.seed} has no straight stretch of {need:.1f} m')
    p, q = cands[int(np.random.default_rng(key + [21]).integers(len(cands)))]
    path = lane_path(world, [p, q])
    ob = make_obstacle(np.random.default_rng(key + [22, AVOID_KINDS.index(kind)]), kind,
                       False, randomize)
    along = abs(math.cos(ob.yaw)) * ob.half[0] + abs(math.sin(ob.yaw)) * ob.half[1]
    near = AVOID_START_S + EGO_HALF_L + float(distance)
    k = path.index_at(near + along)
    ob.x, ob.y = (float(v) for v in path.pts[k])
    ob.yaw = float(path.heading[k] + ob.yaw)
    ob.edge = next(i for i, e in enumerate(world.edges) if set(e) == {p, q})
    pass_s = near + 2 * along + AVOID_PASS_M
    span = path.pts[:path.index_at(pass_s + 1.0) + 1]
    others = [o for o in world.obstacles
              if float(np.linalg.norm(span - np.array([o.x, o.y]), axis=1).min())
              - max(o.half) > AVOID_CLEAR_M]
    course = AvoidCourse(nodes=[p, q], obstacle=ob, distance=float(distance),
                         start_s=AVOID_START_S, near_s=near, far_s=near + 2 * along,
                         pass_s=pass_s)
    return replace(world, obstacles=others + [ob], pedestrians=[], cars=[]), course
