"""A scripted MiniWorld navigator: plan on the room graph, steer to waypoints from the pose.

MiniWorld has no grid and no planner; it exposes its rooms (convex polygons) and, per wall, the
portals (openings) between them. ``RoomGraph`` matches portals of different rooms that lie on
the same wall segment and puts two waypoints at each: one ``APPROACH`` m inside either room on
the portal's normal, so that the agent crosses an opening square to it. Waypoints of one room
see each other (the rooms are convex), so the graph links them all, with Euclidean costs.
``Oracle.set_goal`` runs Dijkstra from the goal once; each step the agent heads for the waypoint
of its room that minimises (distance to it + its distance to the goal), moves on to that
waypoint's successor once within ``REACH`` m (near a portal's waypoint, the waypoint on
its far side is a candidate too), and turns until it faces its target within half
a turn step, else steps forward. Where the straight way to the target would touch a movable
object (boxes, balls: the graph knows walls only), it heads for a point beside the object
first. A forward step that still did not move the agent starts an escape: 2-6 turns to a random
side, then 3 forward steps.
The maze oracle (envs/maze/oracle.py) plans on an occupancy grid instead; the two share only
the idea and the noise model (data/miniworld.py).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from l2world.envs.errors import EnvError
from l2world.envs.miniworld.env import FORWARD, FORWARD_STEP, TURN_LEFT, TURN_RIGHT, TURN_STEP

APPROACH = 0.6  # m: waypoints before and after a portal (agent radius 0.4)
REACH = 0.3  # m: a waypoint counts as reached (two forward steps)
POINT_GOAL_RADIUS = 0.3  # m: a point goal counts as reached
WALL_MARGIN = 0.6  # m: random goals and start poses keep this far from the walls


class RoomGraph:
    """Rooms and portals of a reset MiniWorld env as waypoints with shortest-path edges.

    ``nodes`` float [M, 2] (x, z), ``node_room`` int [M], ``edges[m]``: [(m', cost), ...]."""

    def __init__(self, env):
        u = env.unwrapped
        rooms = u.rooms
        # movable objects (boxes, balls, keys) stand on the floor and block the agent; static
        # ones hang on walls (pictures) or stand outside (WallGap's building)
        self.obstacles = [(e.pos[[0, 2]].astype(float), float(e.radius)) for e in u.entities
                          if e is not u.agent and not e.is_static]
        self.agent_radius = float(u.agent.radius)
        self.outlines = [np.asarray(r.outline, float)[:, [0, 2]] for r in rooms]
        self.normals = [self._inward(o) for o in self.outlines]
        self.areas = np.array([_area(o) for o in self.outlines])
        portals = []  # (room, midpoint [2], inward normal [2])
        for i, r in enumerate(rooms):
            for w, ps in enumerate(r.portals):
                for p in ps:
                    mid = (r.outline[w] + r.edge_dirs[w] * (p["start_pos"] + p["end_pos"]) / 2)
                    portals.append((i, mid[[0, 2]], self.normals[i][w]))
        nodes, node_room, links = [], [], []
        for a in range(len(portals)):
            for b in range(a + 1, len(portals)):
                (i, ma, na), (j, mb, nb) = portals[a], portals[b]
                if i != j and np.linalg.norm(ma - mb) < 1e-3:
                    for room, n in ((i, na), (j, nb)):
                        nodes.append(ma + n * self._depth(room, ma, n))
                        node_room.append(room)
                    links.append((len(nodes) - 2, len(nodes) - 1))
        self.nodes = np.array(nodes, float).reshape(-1, 2)
        self.node_room = np.array(node_room, int)
        self.edges: list[list[tuple[int, float]]] = [[] for _ in nodes]
        self.partner = np.full(len(nodes), -1, int)  # the same portal's node in the other room
        for a, b in links:
            self._link(a, b)
            self.partner[a], self.partner[b] = b, a
        for room in range(len(rooms)):
            ids = np.flatnonzero(self.node_room == room)
            for x in range(len(ids)):
                for y in range(x + 1, len(ids)):
                    self._link(int(ids[x]), int(ids[y]))

    @staticmethod
    def _inward(outline: np.ndarray) -> np.ndarray:
        """Unit inward normals [K, 2] of the edges outline[k] -> outline[k + 1]."""
        d = np.roll(outline, -1, axis=0) - outline
        n = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1, keepdims=True)
        centre = outline.mean(0)
        side = np.sign(((centre - outline) * n).sum(1))
        return n * np.where(side == 0, 1.0, side)[:, None]

    def _link(self, a: int, b: int) -> None:
        cost = float(np.linalg.norm(self.nodes[a] - self.nodes[b]))
        self.edges[a].append((b, cost))
        self.edges[b].append((a, cost))

    def outside(self, p: np.ndarray) -> np.ndarray:
        """float [rooms]: how far ``p`` [2] lies outside each room (negative: inside, by as
        much as its distance to the nearest wall)."""
        return np.array([((o - p) * n).sum(1).max() for o, n in zip(self.outlines, self.normals)])

    def room_of(self, p: np.ndarray) -> int:
        """The room holding ``p`` (in a doorway: the one it is least outside of)."""
        return int(np.argmin(self.outside(p)))

    def _depth(self, room: int, mid: np.ndarray, n: np.ndarray) -> float:
        d = APPROACH
        while self.outside(mid + n * d)[room] > -1e-6 and d > 0.02:
            d /= 2  # a short connecting corridor: stay inside it
        return d

    def distances_to(self, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cost to ``goal`` [M], successor [M]: next node toward the goal, -1 = the goal)."""
        room = self.room_of(goal)
        dist = np.full(len(self.nodes), np.inf)
        succ = np.full(len(self.nodes), -1, int)
        heap = []
        for m in np.flatnonzero(self.node_room == room):
            dist[m] = float(np.linalg.norm(self.nodes[m] - goal))
            heap.append((dist[m], int(m)))
        heapq.heapify(heap)
        while heap:
            d, m = heapq.heappop(heap)
            if d > dist[m]:
                continue
            for k, c in self.edges[m]:
                if d + c < dist[k]:
                    dist[k], succ[k] = d + c, m
                    heapq.heappush(heap, (d + c, k))
        return dist, succ

    def random_point(self, rng: np.random.Generator, margin: float = WALL_MARGIN) -> np.ndarray:
        """A uniform point at least ``margin`` from the walls of a room drawn by floor area."""
        for _ in range(1000):
            room = int(rng.choice(len(self.outlines), p=self.areas / self.areas.sum()))
            lo, hi = self.outlines[room].min(0), self.outlines[room].max(0)
            p = rng.uniform(lo, hi)
            if self.outside(p)[room] <= -margin:
                return p
        raise EnvError("miniworld: no room is wide enough for a random goal")


def _area(outline: np.ndarray) -> float:
    x, z = outline[:, 0], outline[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def heading_to(p: np.ndarray, target: np.ndarray) -> float:
    """MiniWorld's heading (radians) that faces ``target`` from ``p``: forward is
    (cos h, -sin h) in (x, z)."""
    d = target - p
    return math.atan2(-d[1], d[0])


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Oracle:
    """The noise-free navigator of one env; ``act(pose)`` -> action, after ``set_goal``."""

    def __init__(self, graph: RoomGraph, rng: np.random.Generator):
        self.graph, self.rng = graph, rng
        self.goal = None
        self._escape: list[int] = []
        self._last: tuple[np.ndarray, int] | None = None  # (pose, action) of the last step

    def set_goal(self, goal: np.ndarray) -> None:
        self.goal = np.asarray(goal, float)
        self.dist, self.succ = self.graph.distances_to(self.goal)

    def cost_to_goal(self, p: np.ndarray) -> float:
        """Length (m) of the planned path from position ``p`` [2] to the goal."""
        return self._best(p)[1]

    def target(self, p: np.ndarray) -> np.ndarray:
        """The waypoint (or the goal) to head for from position ``p`` [2]."""
        g, best = self.graph, self._best(p)[0]
        while best >= 0 and np.linalg.norm(g.nodes[best] - p) < REACH:
            best = int(self.succ[best])
        return self._around(p, self.goal if best < 0 else g.nodes[best])

    def _around(self, p: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``target``, or a point beside the nearest object that the straight way to it would
        touch (the room graph knows walls only)."""
        g = self.graph
        d = target - p
        length = float(np.linalg.norm(d))
        if length < 1e-9:
            return target
        u = d / length
        hit = None
        for c, r in g.obstacles:
            if np.linalg.norm(c - target) < 1e-6:
                continue  # the goal box itself
            along = float(np.dot(c - p, u))
            clear = r + g.agent_radius + 0.1
            off = c - p - along * u
            if 0 < along < length and np.linalg.norm(off) < clear:
                if hit is None or along < hit[0]:
                    hit = (along, c, off, clear)
        if hit is None:
            return target
        _, c, off, clear = hit
        n = np.array([-u[1], u[0]])
        side = -np.sign(np.dot(off, n)) or 1.0  # pass on the side the way already leans to
        room = g.room_of(p)
        for s in (side, -side):
            q = c + s * n * (clear + 0.2)
            if g.outside(q)[room] < -g.agent_radius:
                return q
        return target

    def _best(self, p: np.ndarray) -> tuple[int, float]:
        """(the node to head for, -1: the goal itself; path length through it)."""
        g = self.graph
        room = g.room_of(p)
        ids = np.flatnonzero(g.node_room == room)
        near = ids[np.linalg.norm(g.nodes[ids] - p, axis=1) < APPROACH]
        # within APPROACH of a portal's node the agent may head through it: without this it
        # would turn back to that node whenever a step took it just past REACH of it
        ids = np.concatenate([ids, g.partner[near]])
        best, cost = -1, np.inf
        if g.room_of(self.goal) == room:
            cost = float(np.linalg.norm(self.goal - p))
        for m in ids:
            c = float(np.linalg.norm(g.nodes[m] - p)) + self.dist[m]
            if c < cost:
                best, cost = int(m), c
        return best, cost

    def act(self, pose: np.ndarray) -> int:
        if self.goal is None:
            raise EnvError("Oracle.act before set_goal")
        if self._last is not None:
            last_pose, last_action = self._last
            if last_action == FORWARD and np.allclose(last_pose[:2], pose[:2]) and not self._escape:
                turn = TURN_LEFT if self.rng.random() < 0.5 else TURN_RIGHT
                self._escape = [turn] * int(self.rng.integers(2, 7)) + [FORWARD] * 3
        if self._escape:
            return self._escape.pop(0)
        err = wrap(heading_to(pose[:2], self.target(pose[:2])) - pose[2])
        if abs(err) <= math.radians(TURN_STEP) / 2 + 1e-9:
            return FORWARD
        return TURN_LEFT if err > 0 else TURN_RIGHT

    def record(self, pose: np.ndarray, action: int) -> None:
        """The pose an action was taken from and the action (the oracle's or a noisy one)."""
        self._last = (np.array(pose), int(action))


def goal_radius(env, entity=None) -> float:
    """Distance at which a goal counts as reached: MiniWorld's own ``near`` for an object,
    ``POINT_GOAL_RADIUS`` for a point."""
    if entity is None:
        return POINT_GOAL_RADIUS
    return env.unwrapped.agent.radius + entity.radius + 1.1 * FORWARD_STEP
