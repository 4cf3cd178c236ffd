"""The arm's collision geometry: which geom pairs can touch, how far apart they are, and
how fast their distance can change with the joints (:class:`CollisionPairs`).

**The pairs** (:func:`contact_pairs`) are MuJoCo's own: its explicit ``<pair>`` elements,
and the dynamic pairs its collision filter admits. A dynamic pair is two geoms whose
bodies are not welded together (``body_weldid``), not both without degrees of freedom,
not parent and child (unless ``filterparent`` is disabled; the world body is nobody's
parent here), not excluded by an ``<exclude>`` of their bodies, and compatible by
``contype``/``conaffinity``; none with contacts disabled in the model's options. Of
those, refgov keeps the pairs the arm moves (at least one geom on a body an arm joint
moves): a table and a wall never meet. ``tests/test_collision.py`` checks the rules
against MuJoCo's collision pipeline with every margin raised.

**The levers** bound how fast a pair's distance can change: |dd/dq_i| <= L[p, i]. Moving
joint i moves the bodies after it rigidly, so only a pair with exactly one geom among
them changes its distance, at most by the speed of that geom's farthest point per unit
qdot_i: its distance from the joint's anchor for a hinge (bounded by the triangle
inequality along the body tree: each body's offset, twice each hinge's anchor offset,
each slide's travel, the geom's offset and bounding radius) and 1 for a slide. The
bound holds at every configuration, so |d(q') - d(q)| <= sum_i L[p, i] |q'_i - q_i|.

**Distances** are MuJoCo's (``mj_geomDistance``, signed: negative in penetration), with
their gradient in q from the two nearest points and ``mj_jac``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from refgov.arm import Arm

__all__ = [
    "DEFAULT_MIN_DISTANCE_M",
    "CollisionPairs",
    "ContactMonitor",
    "contact_pairs",
]

DEFAULT_MIN_DISTANCE_M = 0.01
"""The distance the governor keeps between every pair that can touch, m (``--min-distance``)."""

FAR_M = 1.0
"""Distances are computed up to this far, m; farther pairs read as this far."""


def contact_pairs(model: mujoco.MjModel) -> list[tuple[int, int]]:
    """The geom pairs MuJoCo's collision detection can make a contact between (module
    docstring), each (g1, g2) with g1 < g2, sorted; none when contacts are disabled."""
    disabled = int(model.opt.disableflags)
    flags = mujoco.mjtDisableBit
    if disabled & (int(flags.mjDSBL_CONTACT) | int(flags.mjDSBL_CONSTRAINT)):
        return []
    pairs = {
        (min(int(a), int(b)), max(int(a), int(b)))
        for a, b in zip(model.pair_geom1, model.pair_geom2, strict=True)
    }
    filter_parent = not disabled & int(flags.mjDSBL_FILTERPARENT)
    excluded = {int(s) for s in model.exclude_signature}
    weld = model.body_weldid
    parent_weld = weld[model.body_parentid[weld]]
    dofs = model.body_dofnum
    body = model.geom_bodyid
    ct, ca = model.geom_contype, model.geom_conaffinity
    for g1 in range(model.ngeom):
        for g2 in range(g1 + 1, model.ngeom):
            b1, b2 = int(body[g1]), int(body[g2])
            w1, w2 = int(weld[b1]), int(weld[b2])
            if w1 == w2 or (dofs[w1] == 0 and dofs[w2] == 0):
                continue
            if filter_parent and w1 and w2 and (w1 == parent_weld[w2] or w2 == parent_weld[w1]):
                continue
            if not ((ct[g1] & ca[g2]) or (ct[g2] & ca[g1])):
                continue
            lo, hi = min(b1, b2), max(b1, b2)
            if ((lo << 16) + hi) in excluded:
                continue
            pairs.add((g1, g2))
    return sorted(pairs)


def _reach(model: mujoco.MjModel, b: int) -> float:
    """How far body b's origin can be from its parent's, m, at any configuration."""
    reach = float(np.linalg.norm(model.body_pos[b]))
    for j in range(int(model.body_jntadr[b]), int(model.body_jntadr[b] + model.body_jntnum[b])):
        kind = int(model.jnt_type[j])
        if kind == int(mujoco.mjtJoint.mjJNT_SLIDE):
            lo, hi = model.jnt_range[j]
            limited = bool(model.jnt_limited[j])
            reach += max(abs(lo), abs(hi)) if limited else np.inf
        elif kind == int(mujoco.mjtJoint.mjJNT_HINGE):
            reach += 2.0 * float(np.linalg.norm(model.jnt_pos[j]))
        else:  # a ball or free joint: no bound
            reach = np.inf
    return reach


@dataclass(eq=False)
class CollisionPairs:
    """The pairs an arm's motion can bring into contact, their levers and distances.

    Attributes:
        arm: the arm.
        pairs: (P, 2) geom ids, the pairs of :func:`contact_pairs` that the arm moves.
        levers: (P, n) L[p, i] bounds |dd_p/dq_i| (module docstring), m/rad (m/m on a
            slide).
    """

    arm: Arm
    pairs: np.ndarray = field(init=False)
    levers: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        model = self.arm.model
        self._model = self.arm.new_model()
        self._data = mujoco.MjData(self._model)
        joints = [model.joint(name).id for name in self.arm.joint_names]
        moves = np.zeros((len(joints), model.nbody), dtype=bool)  # joint i moves body b
        for i, j in enumerate(joints):
            moves[i] = self._subtree(int(model.jnt_bodyid[j]))
        body = model.geom_bodyid
        kept = [
            (a, b)
            for a, b in contact_pairs(model)
            if moves[:, body[a]].any() or moves[:, body[b]].any()
        ]
        self.pairs = np.array(kept, dtype=int).reshape(-1, 2)
        levers = np.zeros((len(kept), len(joints)))
        for p, (a, b) in enumerate(kept):
            for i, j in enumerate(joints):
                on_a, on_b = moves[i, body[a]], moves[i, body[b]]
                if on_a != on_b:  # only one of them moves with joint i
                    levers[p, i] = self._lever(j, int(a if on_a else b))
        self.levers = levers
        self._jacp = np.zeros((3, model.nv))
        self._jacq = np.zeros((3, model.nv))
        self._fromto = np.zeros(6)
        self._placed: object = None
        self._geoms = [(int(a), int(b), int(body[a]), int(body[b])) for a, b in self.pairs.tolist()]
        dof = self.arm.dof_ids
        self._dof = None if np.array_equal(dof, np.arange(model.nv)) else dof

    def __len__(self) -> int:
        return len(self.pairs)

    def _subtree(self, root: int) -> np.ndarray:
        """(nbody,) whether each body is ``root`` or one of its descendants."""
        model = self.arm.model
        inside = np.zeros(model.nbody, dtype=bool)
        inside[root] = True
        for b in range(root + 1, model.nbody):  # MuJoCo orders parents before children
            inside[b] = inside[int(model.body_parentid[b])]
        return inside

    def _lever(self, joint: int, geom: int) -> float:
        """The speed of geom's farthest point per unit speed of ``joint``."""
        model = self.arm.model
        if int(model.jnt_type[joint]) == int(mujoco.mjtJoint.mjJNT_SLIDE):
            return 1.0
        if int(model.geom_type[geom]) in (
            int(mujoco.mjtGeom.mjGEOM_PLANE),
            int(mujoco.mjtGeom.mjGEOM_HFIELD),
        ):
            return np.inf  # unbounded geometry moved by the joint
        top = int(model.jnt_bodyid[joint])
        b = int(model.geom_bodyid[geom])
        span = float(np.linalg.norm(model.jnt_pos[joint]))
        while b != top:
            span += _reach(model, b)
            b = int(model.body_parentid[b])
        return span + float(np.linalg.norm(model.geom_pos[geom])) + float(model.geom_rbound[geom])

    def pair_names(self, p: int) -> str:
        """``'geom a' and 'geom b'`` of pair p, for messages."""
        model = self.arm.model
        a, b = (int(g) for g in self.pairs[p])
        return f"geoms {_geom_name(model, a)} and {_geom_name(model, b)}"

    def set_configuration(self, q: np.ndarray, key: object = None) -> None:
        """Place the arm at joint angles ``q`` (kinematics on the private data). With a
        ``key``, nothing is done when the last placement had the same key (the caller's
        promise that ``q`` is the same)."""
        if key is not None and key == self._placed:
            return
        self._data.qpos[self.arm.qpos_ids] = q
        mujoco.mj_kinematics(self._model, self._data)
        mujoco.mj_comPos(self._model, self._data)  # the Jacobians need cdof
        self._placed = key

    def distance(self, p: int, distmax: float = FAR_M) -> float:
        """Pair p's signed distance at the configuration set last, m (``distmax`` for
        pairs farther than it)."""
        a, b = self._geoms[p][:2]
        return float(mujoco.mj_geomDistance(self._model, self._data, a, b, distmax, self._fromto))

    def distances(self, q: np.ndarray, distmax: float = FAR_M) -> np.ndarray:
        """(P,) every pair's signed distance at joint angles ``q``, m."""
        self.set_configuration(q)
        return np.array([self.distance(p, distmax) for p in range(len(self.pairs))])

    def gradient(self, p: int, distance: float) -> np.ndarray:
        """(n,) dd_p/dq at the configuration set last, whose distance :meth:`distance`
        just returned below its ``distmax`` (its nearest points are the last ones
        computed): the unit direction between the nearest points times the difference
        of their Jacobians."""
        model, data = self._model, self._data
        a, b, body_a, body_b = self._geoms[p]
        fromto = self._fromto
        gap = fromto[3:] - fromto[:3]
        length = math.sqrt(float(np.dot(gap, gap)))
        if length < 1e-12:  # touching: the direction from the geoms' centres
            gap = data.geom_xpos[b] - data.geom_xpos[a]
            length = math.sqrt(float(np.dot(gap, gap)))
            if length < 1e-12:
                return np.zeros(self.arm.n)
        elif distance < 0:  # in penetration the nearest points cross over
            length = -length
        mujoco.mj_jac(model, data, self._jacp, None, fromto[:3], body_a)
        mujoco.mj_jac(model, data, self._jacq, None, fromto[3:], body_b)
        row = np.dot(gap, self._jacq - self._jacp) / length
        return row if self._dof is None else row[self._dof]


def _geom_name(model: mujoco.MjModel, g: int) -> str:
    name = model.geom(g).name
    body = model.body(int(model.geom_bodyid[g])).name
    return f"{name!r}" if name else f"#{g} of body {body!r}"


class ContactMonitor:
    """What a run's plant did with its collision geometry: the physics steps with a
    contact acting between the arm's pairs, and the closest the pairs came.

    Call :meth:`observe` after each ``mj_step`` of the plant: its contacts and geom
    positions are then those of the state the step started from (the row of the run's
    arrays), with the Euler and implicit integrators.

    Args:
        pairs: the arm's pairs (:class:`CollisionPairs`).
        model, data: the plant's.
    """

    def __init__(self, pairs: CollisionPairs, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data
        self.pairs = [(int(a), int(b)) for a, b in pairs.pairs]
        self._known = set(self.pairs)
        self.contact_steps = 0
        self.closest_m = np.inf

    def observe(self) -> None:
        data = self.data
        if data.ncon:
            contact = data.contact
            for k in range(data.ncon):
                g1, g2 = int(contact.geom1[k]), int(contact.geom2[k])
                if int(contact.exclude[k]) == 0 and (min(g1, g2), max(g1, g2)) in self._known:
                    self.contact_steps += 1
                    break
        # each distance up to the closest so far: a farther pair ends early
        cap = FAR_M if not np.isfinite(self.closest_m) else self.closest_m
        model, distance = self.model, mujoco.mj_geomDistance
        for a, b in self.pairs:
            d = distance(model, data, a, b, cap, None)
            if d < cap:
                cap = d
        self.closest_m = min(self.closest_m, cap)

    def metrics(self) -> dict[str, float | int | None]:
        """``contact_steps`` and ``min_distance_m`` (None: no pair within :data:`FAR_M`)."""
        closest = self.closest_m
        return {
            "contact_steps": int(self.contact_steps),
            "min_distance_m": float(closest) if closest < FAR_M else None,
        }
