"""Vectorised kinematics, collisions and sensors of a swarm of disc-shaped robots in a walled square.

Every function works on all agents at once (arrays over agents and agent pairs; no Python loop per agent or pair),
so a step of 100 agents costs a few ``(100, 100)`` array operations.

- **Kinematics** (:func:`unicycle_step`): a unicycle, ``heading += omega``, ``position += v (cos, sin)(heading)``
  with the speed and turn rate of each step bounded.
- **Collisions** (:func:`resolve_collisions`): discs do not overlap each other or the walls. Overlaps are removed
  by projection (position-based dynamics, Jacobi iterations): each overlapping pair is pushed apart along the line
  between the centres, by the overlap shared equally (equal masses), and discs are clamped inside the walls, until
  no overlap exceeds a tolerance. For two discs this is exact in one iteration; a disc driven into a resting one
  pushes it by half the overlap (an inelastic collision of equal masses), which is what lets agents push an
  intruder.
- **Sensors**: :func:`ray_distances` casts rays (the bump sensors) against the other discs and the walls;
  :func:`pair_geometry` gives the distance and the bearing of every agent from every other, and
  :func:`histogram` counts neighbours in distance (and bearing) bins.

Why numpy rather than Box2D or pymunk (``benchmarks/results/swarm_step_time.md``): correctness first. Agents are
velocity-controlled robots, so an engine sees a new velocity every step; Box2D and pymunk resolve contacts softly
and then leave discs overlapping by 1.2 to 1.9 radii after a step (they pass through each other), and by 5 to 13 %
(Box2D) or 55 % (pymunk) of a radius with 10 substeps, while the projection here leaves less than ``1e-5`` radii in
those scenes (a jam of tens of discs pressed into a corner can keep a few hundredths of a radius when the iteration
cap is reached) and is exact in the cases tested by hand (``tests/test_swarm_envs.py``). It costs more: 2 to 9 times
Box2D's time with substeps. But the physics is about 5 % of a TRPO run's time on Edge with 10 agents (the rest:
sensors, PettingZoo's dicts and the learner), so a faster engine would save little; and it needs no extra
dependency.
"""

from __future__ import annotations

import numpy as np

__all__ = ["histogram", "pair_geometry", "ray_distances", "resolve_collisions", "unicycle_step", "wrap_angle"]


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``[-pi, pi)``.

    :param angle: angles (radians), any shape.
    :return: the wrapped angles.
    """
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def unicycle_step(
    position: np.ndarray, heading: np.ndarray, actions: np.ndarray, max_speed: float, max_turn: float
) -> tuple[np.ndarray, np.ndarray]:
    """One kinematic step of unicycle agents (before collisions).

    ``heading' = heading + max_turn * a_1``, then ``position' = position + max_speed * a_0 (cos, sin)(heading')``,
    with the actions clipped to ``[-1, 1]``.

    :param position: ``(n, 2)`` centres.
    :param heading: ``(n,)`` headings (radians).
    :param actions: ``(n, 2)`` (forward speed, turn rate), each in ``[-1, 1]``.
    :param max_speed: distance per step at ``a_0 = 1``.
    :param max_turn: radians per step at ``a_1 = 1``.
    :return: the new positions ``(n, 2)`` and headings ``(n,)`` (wrapped into ``[-pi, pi)``).
    """
    a = np.clip(actions, -1.0, 1.0)
    new_heading = wrap_angle(heading + max_turn * a[:, 1])
    step = max_speed * a[:, 0]
    new_position = position + step[:, None] * np.stack([np.cos(new_heading), np.sin(new_heading)], axis=1)
    return new_position, new_heading


def resolve_collisions(
    position: np.ndarray,
    radius: float,
    size: float,
    movable: np.ndarray | None = None,
    max_iterations: int = 100,
    tolerance: float = 1e-6,
) -> np.ndarray:
    """Remove the overlaps of equal discs with each other and with the walls of the square ``[0, size]^2``.

    Jacobi projection: in each iteration every overlapping pair ``(i, j)`` with overlap ``o = 2 radius - |p_j -
    p_i|`` moves apart along ``n = (p_j - p_i) / |p_j - p_i|``, ``p_i -= o n / 2`` and ``p_j += o n / 2`` (a disc
    that is not movable stays, and the other takes the whole ``o``); the displacements of all pairs are summed, then
    every disc is clamped to ``[radius, size - radius]``. Iterations stop once no overlap exceeds ``tolerance``, or
    after ``max_iterations`` (then a jam of many discs pressed together can keep small overlaps: 0.03 radii for 100
    discs driven into a corner). They run over the pairs closer than two diameters (found with one ``(n, n)``
    distance matrix); a final check over all pairs starts another round if the projection made new contacts.
    Coincident centres are separated along a direction fixed by the pair's indices.

    :param position: ``(n, 2)`` centres (not changed).
    :param radius: the discs' radius.
    :param size: the side of the square.
    :param movable: ``(n,)`` which discs collisions may move (None: all).
    :param max_iterations: the most projection iterations.
    :param tolerance: the largest overlap left.
    :return: the resolved centres ``(n, 2)``.
    """
    p = np.array(position, dtype=np.float64, copy=True)
    n = p.shape[0]
    np.clip(p, radius, size - radius, out=p)
    if n < 2:
        return p
    weight = np.ones(n) if movable is None else np.asarray(movable, dtype=np.float64)
    diameter = 2.0 * radius
    iterations = 0
    while iterations < max_iterations:
        delta = p[None, :, :] - p[:, None, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", delta, delta))
        i, j = np.nonzero(np.triu(dist < 2 * diameter, k=1))
        if i.size == 0 or (diameter - dist[i, j]).max() <= tolerance:
            break
        total = weight[i] + weight[j]
        share_i = np.divide(weight[i], total, out=np.zeros(i.size), where=total > 0)
        share_j = np.divide(weight[j], total, out=np.zeros(i.size), where=total > 0)
        # a fixed separating direction for coincident centres (never met in practice, but then never a NaN)
        golden = (i + 2 * j) * 2.399963229728653
        fallback = np.stack([np.cos(golden), np.sin(golden)], axis=1)
        targets = np.concatenate(
            [np.stack([2 * i, 2 * i + 1], axis=1).ravel(), np.stack([2 * j, 2 * j + 1], axis=1).ravel()]
        )
        while iterations < max_iterations:
            iterations += 1
            d = p[j] - p[i]
            length = np.sqrt(np.einsum("kd,kd->k", d, d))
            overlap = diameter - length
            if overlap.max() <= tolerance:
                break
            touching = overlap > 0.0
            normal = np.where((length > 1e-12)[:, None], d / np.maximum(length, 1e-12)[:, None], fallback)
            push = np.where(touching, overlap, 0.0)[:, None] * normal
            # one bincount sums every pair's displacement into both of its discs, both axes (flat index 2 k + axis)
            weights = np.concatenate([-(push * share_i[:, None]).ravel(), (push * share_j[:, None]).ravel()])
            p += np.bincount(targets, weights=weights, minlength=2 * n).reshape(n, 2)
            np.clip(p, radius, size - radius, out=p)
    return p


def ray_distances(
    origin: np.ndarray,
    angle: np.ndarray,
    centres: np.ndarray,
    radius: float,
    size: float,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """The distance from each ray's origin to the first disc or wall it meets.

    A ray ``o + t u`` (``t >= 0``) meets the disc of centre ``c`` at ``t = b - sqrt(radius^2 - h^2)`` with
    ``b = (c - o) . u`` and ``h^2 = |c - o|^2 - b^2`` (when ``h <= radius`` and the disc is ahead); a ray that
    starts inside a disc meets it at ``t = 0``. Walls are the sides of ``[0, size]^2``.

    :param origin: ``(n, 2)`` ray origins (one per agent).
    :param angle: ``(n, m)`` ray directions (radians), ``m`` rays per origin.
    :param centres: ``(k, 2)`` disc centres.
    :param radius: the discs' radius.
    :param size: the side of the square.
    :param exclude: ``(n, k)`` discs each origin ignores (its own body), or None.
    :return: ``(n, m)`` distances (finite: a ray always meets a wall).
    """
    u = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (n, m, 2)
    # walls: the smallest positive t at which x or y leaves [0, size]
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(u[..., 0] > 0, (size - origin[:, None, 0]) / u[..., 0], (0.0 - origin[:, None, 0]) / u[..., 0])
        ty = np.where(u[..., 1] > 0, (size - origin[:, None, 1]) / u[..., 1], (0.0 - origin[:, None, 1]) / u[..., 1])
    t_wall = np.fmin(np.where(np.isfinite(tx), tx, np.inf), np.where(np.isfinite(ty), ty, np.inf))
    t_wall = np.maximum(t_wall, 0.0)
    if centres.shape[0] == 0:
        return t_wall
    rel = centres[None, :, :] - origin[:, None, :]  # (n, k, 2)
    b = np.einsum("nmd,nkd->nmk", u, rel)  # (n, m, k)
    rel2 = np.einsum("nkd,nkd->nk", rel, rel)[:, None, :]
    h2 = rel2 - b * b
    r2 = radius * radius
    inside = rel2 <= r2
    hit = (h2 <= r2) & (b > 0.0)
    t_disc = np.where(inside, 0.0, np.where(hit, b - np.sqrt(np.maximum(r2 - h2, 0.0)), np.inf))
    if exclude is not None:
        t_disc = np.where(exclude[:, None, :], np.inf, t_disc)
    return np.minimum(t_wall, t_disc.min(axis=-1))


def pair_geometry(position: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where every agent sees every other.

    :param position: ``(n, 2)`` centres.
    :param heading: ``(n,)`` headings.
    :return: ``dist[i, j] = |p_j - p_i|``, ``bearing[i, j]`` the angle of ``p_j - p_i`` from ``i``'s heading and
        ``relative_heading[i, j] = heading_j - heading_i`` (both wrapped into ``[-pi, pi)``), each ``(n, n)``.
    """
    delta = position[None, :, :] - position[:, None, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", delta, delta))
    bearing = wrap_angle(np.arctan2(delta[..., 1], delta[..., 0]) - heading[:, None])
    relative_heading = wrap_angle(heading[None, :] - heading[:, None])
    return dist, bearing, relative_heading


def histogram(
    dist: np.ndarray,
    bearing: np.ndarray | None,
    counted: np.ndarray,
    max_distance: float,
    n_distance: int,
    n_bearing: int,
    normaliser: float,
) -> np.ndarray:
    """Per agent, the neighbours it counts, binned by distance (and bearing).

    Distance bin ``floor(n_distance d / max_distance)`` (``d < max_distance``), bearing bin
    ``floor(n_bearing (bearing + pi) / 2 pi)``; each count is divided by ``normaliser``.

    :param dist: ``(n, k)`` distances.
    :param bearing: ``(n, k)`` bearings, or None for a 1-D histogram over distance.
    :param counted: ``(n, k)`` which pairs count (in range, of the right kind, not the agent itself).
    :param max_distance: the sensing range.
    :param n_distance: distance bins.
    :param n_bearing: bearing bins (ignored without ``bearing``).
    :param normaliser: what each count is divided by.
    :return: ``(n, n_distance)`` or ``(n, n_distance * n_bearing)`` (distance-major).
    """
    n = dist.shape[0]
    counted = counted & (dist < max_distance)
    d_bin = np.minimum((dist * (n_distance / max_distance)).astype(np.int64), n_distance - 1)
    if bearing is None:
        n_bins, bins = n_distance, d_bin
    else:
        b_bin = np.minimum(((bearing + np.pi) * (n_bearing / (2 * np.pi))).astype(np.int64), n_bearing - 1)
        n_bins, bins = n_distance * n_bearing, d_bin * n_bearing + np.clip(b_bin, 0, n_bearing - 1)
    rows = np.broadcast_to(np.arange(n)[:, None], dist.shape)
    flat = (rows * n_bins + bins)[counted]
    return np.bincount(flat, minlength=n * n_bins).reshape(n, n_bins) / normaliser
