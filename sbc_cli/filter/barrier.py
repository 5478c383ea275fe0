"""The safety filter: barrier rows from a distance map, then the exact QP (paper eqs. 12-16).

For a robot with single-integrator dynamics x' = u + w and one gate whose distance map
gives d(x) (metres, a certified lower bound; -1 inside the obstacle) and its unit gradient
g(x), the safety function is h = d^2 - R^2 and the barrier condition
h' + gamma h >= 0 for every admissible noise w becomes one linear row in u::

    2 d g.u >= -gamma (d^2 - R^2) + C + D

with C = max_w (-2 d g.w) the worst case of the noise (box |w_i| <= dw_i:
C = 2|d| sum_i |g_i| dw_i; ball |w| <= dw: C = 2|d| |g| dw) and D the optional
discrete-time term (see ``sbc_rows``). One row per gate in view; the filter returns the
command nearest the nominal one that satisfies every row and ||u|| <= alpha (``qp``).
A filter may hold several maps (a gate map, a pole map, ...): each pose then names the map
of its object, and every object in view still gives one row of the same form.
See docs/filter.md for the derivation and the guarantees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import GatePose, gate_from_world_points, world_from_gate_vectors
from .qp import max_margin, solve_sbc_qp

__all__ = [
    "FilterStatus",
    "FilterConfig",
    "FilterResult",
    "BatchFilterResult",
    "SafetyFilter",
    "sbc_rows",
    "noise_constant",
]


class FilterStatus(IntEnum):
    """Outcome per state; the first three values equal those of ``qp.QPStatus``."""

    UNMODIFIED = 0  # the nominal command satisfies every certificate and ||u|| <= alpha
    MODIFIED = 1  # replaced by the nearest command that does
    INFEASIBLE = 2  # no command in the ball satisfies all rows: max-margin command
    COLLISION = 3  # the state is inside an obstacle (d = -1): escape command along grad


def _finite_nonneg(name: str, value: float, parameter: str | None = None) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise InputError(f"{name} must be a finite number >= 0, got {value!r}", parameter=parameter or name)
    return v


@dataclass(frozen=True)
class FilterConfig:
    """Parameters of the safety filter, SI units throughout.

    Attributes
    ----------
    gamma_per_s : float, default 10.0
        Class-K gain gamma of h' >= -gamma h, 1/s, > 0 (the paper takes gamma >> 0; at
        10/s a drone may close on a bar at up to gamma (d^2 - R^2) / (2 d), about 3 m/s
        at d = 1 m). With ``dt_s`` set, gamma*dt <= 1.
    radius_m : float, default 0.3
        Safety buffer R: the safe set is d >= R, metres, >= 0 (about a small racing
        drone's radius; the gate's 1.5 m opening keeps 0.9 m of free width).
    alpha_mps : float, default 5.0
        Bound on the command, ||u|| <= alpha, m/s, >= 0 (a racing-drone speed; set it to
        the policy's actual velocity limit, or every faster command counts as modified).
    noise_box_mps : tuple of 3 floats or None, default None
        Process noise |w_i| <= dw_i per world axis, m/s.
    noise_ball_mps : float, default 0.0
        Process noise |w| <= dw, m/s. At most one of box and ball may be non-zero.
    certified : bool, default True
        Ask the map for certified lower bounds of the distance (``dmap.sample``).
    dt_s : float or None, default None
        Control period for the discrete-time form; None: continuous-time rows.
    semiconvexity_per_m : float, default 0.0
        kappa >= 0 in the assumed bound d(x + s) >= d(x) + g.s - kappa/2 |s|^2 over one step
        (0 is exact for convex obstacles). Needs ``dt_s``.
    """

    gamma_per_s: float = 10.0
    radius_m: float = 0.3
    alpha_mps: float = 5.0
    noise_box_mps: tuple[float, float, float] | None = None
    noise_ball_mps: float = 0.0
    certified: bool = True
    dt_s: float | None = None
    semiconvexity_per_m: float = 0.0

    def __post_init__(self):
        g = float(self.gamma_per_s)
        if not math.isfinite(g) or g <= 0:
            raise InputError(
                f"gamma_per_s must be a finite number > 0, got {self.gamma_per_s!r}", parameter="gamma_per_s"
            )
        _finite_nonneg("radius_m", self.radius_m)
        _finite_nonneg("alpha_mps", self.alpha_mps)
        ball = _finite_nonneg("noise_ball_mps", self.noise_ball_mps)
        box = self.noise_box_mps
        if box is not None:
            try:
                box = tuple(float(x) for x in box)
            except (TypeError, ValueError):
                raise InputError("noise_box_mps must be three numbers (m/s)", parameter="noise_box_mps") from None
            if len(box) != 3:
                raise InputError(f"noise_box_mps must have 3 entries, got {len(box)}", parameter="noise_box_mps")
            for x in box:
                _finite_nonneg("noise_box_mps entries", x, parameter="noise_box_mps")
            if ball > 0 and any(box):
                raise InputError("give either noise_box_mps or noise_ball_mps, not both", parameter="noise_box_mps")
            object.__setattr__(self, "noise_box_mps", box)
        if self.dt_s is not None:
            dt = float(self.dt_s)
            if not math.isfinite(dt) or dt <= 0:
                raise InputError(f"dt_s must be a finite number > 0, got {self.dt_s!r}", parameter="dt_s")
            if g * dt > 1.0:
                raise InputError(
                    f"gamma_per_s * dt_s = {g * dt:g} > 1: the discrete-time guarantee "
                    "h[k+1] >= (1 - gamma dt) h[k] needs gamma dt <= 1",
                    parameter="dt_s",
                )
        k = _finite_nonneg("semiconvexity_per_m", self.semiconvexity_per_m)
        if k > 0 and self.dt_s is None:
            raise InputError("semiconvexity_per_m > 0 needs dt_s (it is a per-step term)", parameter="dt_s")
        if not isinstance(self.certified, bool):
            raise InputError("certified must be True or False", parameter="certified")

    @property
    def noise_speed_mps(self) -> float:
        """W = max |w| over the noise set: |dw| (box) or dw (ball), m/s."""
        if self.noise_box_mps is not None and any(self.noise_box_mps):
            return math.sqrt(sum(x * x for x in self.noise_box_mps))
        return float(self.noise_ball_mps)

    @property
    def step_term_m2ps(self) -> float:
        """D / d = kappa dt (alpha + W)^2 of the discrete-time row, m/s (0 if continuous)."""
        if self.dt_s is None or self.semiconvexity_per_m == 0:
            return 0.0
        v = self.alpha_mps + self.noise_speed_mps
        return self.semiconvexity_per_m * self.dt_s * v * v


def noise_constant(d, grad, config: FilterConfig) -> np.ndarray:
    """C = max_w -2 d g.w: box 2|d| sum_i |g_i| dw_i, ball 2|d| |g| dw; d (...,), grad (..., 3) -> (...,)."""
    d = np.asarray(d, dtype=float)
    g = np.asarray(grad, dtype=float)
    # the sums are written out, terms in order: a matrix product's order depends on the BLAS,
    # and SafetyFilter.step (a compiled kernel) must give the same bits
    if config.noise_box_mps is not None and any(config.noise_box_mps):
        dw = config.noise_box_mps
        w = np.abs(g[..., 0]) * dw[0] + np.abs(g[..., 1]) * dw[1] + np.abs(g[..., 2]) * dw[2]
    elif config.noise_ball_mps > 0:
        w = np.sqrt(g[..., 0] * g[..., 0] + g[..., 1] * g[..., 1] + g[..., 2] * g[..., 2]) * config.noise_ball_mps
    else:
        return np.zeros(np.broadcast_shapes(d.shape, g.shape[:-1]))
    return 2.0 * np.abs(d) * w


def sbc_rows(d, grad, config: FilterConfig):
    """Rows of 2 d g.u >= -gamma (d^2 - R^2) + C + kappa d dt (alpha + W)^2, as A u >= b.

    Parameters
    ----------
    d : array_like, shape (N, m)
        Distances, metres; must be >= 0 (collision entries, d < 0, give void rows
        A = 0, b = 0 -- the caller must report them, as ``SafetyFilter`` does).
    grad : array_like, shape (N, m, 3)
        Unit gradients of d in the frame of u (world).
    config : FilterConfig

    Returns
    -------
    A : ndarray, shape (N, m, 3)
        2 d g.
    b : ndarray, shape (N, m)
        -gamma (d^2 - R^2) + C + D, with C from ``noise_constant`` and D = 0 unless
        ``config.dt_s`` and ``config.semiconvexity_per_m`` are set.

    Raises
    ------
    InputError
        On shape mismatch or NaN/inf.
    """
    d = np.asarray(d, dtype=float)
    g = np.asarray(grad, dtype=float)
    if g.shape != d.shape + (3,):
        raise InputError(f"grad must have shape {d.shape + (3,)} to match d, got {g.shape}")
    if not (np.isfinite(d).all() and np.isfinite(g).all()):
        raise InputError("d or grad contains NaN or infinite values")
    R = config.radius_m
    ok = d >= 0
    dd = np.where(ok, d, 0.0)
    A = (2.0 * dd)[..., None] * g
    b = -config.gamma_per_s * (dd * dd - R * R) + noise_constant(dd, g, config)
    b = b + dd * config.step_term_m2ps
    A = np.where(ok[..., None], A, 0.0)
    b = np.where(ok, b, 0.0)
    return A, b


# states filtered at once; larger batches are cut into blocks of this size
_BLOCK_STATES = 1 << 14


class FilterResult(NamedTuple):
    """Output of ``SafetyFilter.filter`` for N states and G gates (``step``: no N axis).

    Attributes
    ----------
    u : ndarray (N, 3)
        Safe command, world frame, m/s; ||u|| <= alpha.
    modified : ndarray (N,) bool
        u differs from the nominal command (status != UNMODIFIED).
    feasible : ndarray (N,) bool
        Every certificate row holds (status UNMODIFIED or MODIFIED).
    status : ndarray (N,) int8
        ``FilterStatus`` values.
    margin : ndarray (N,)
        min over rows of a_i.u - b_i (slack of the certificate, m^2/s, >= -tolerance when
        feasible); +inf with no row (no gate in the map), -inf in collision.
    d : ndarray (N, G)
        Map distance per gate, metres (-1 in collision or contact; outside the map's box
        the map's conservative bound; NaN for a gate not in view).
    grad : ndarray (N, G, 3)
        Unit gradient of d per gate, world frame.
    h : ndarray (N, G)
        d^2 - R^2, m^2 (-inf in collision, NaN for a gate not in view).

    The results of :meth:`SafetyFilter.filter` and ``filter_blocks`` are a
    :class:`BatchFilterResult`: the same fields, and ``in_map`` beside them.
    """

    u: np.ndarray
    modified: np.ndarray
    feasible: np.ndarray
    status: np.ndarray
    margin: np.ndarray
    d: np.ndarray
    grad: np.ndarray
    h: np.ndarray


class BatchFilterResult(FilterResult):
    """A :class:`FilterResult` of N states (``SafetyFilter.filter``, ``filter_blocks``) with, beside
    its fields, ``in_map`` (N, G) bool: the state lies in the gate's map grid, so that its row comes
    from the stored distances (False outside the grid, where the row is the map's outside-the-box
    bound, and for a gate not in view). Not a field: the fields stay those of ``step``'s result.
    """

    # no __slots__: each instance carries its in_map

    @classmethod
    def of(cls, result: FilterResult, in_map: np.ndarray) -> BatchFilterResult:
        """``result``'s fields with ``in_map`` (N, G) bool."""
        out = cls(*result)
        out.in_map = in_map
        return out


class SafetyFilter:
    """Minimal modification of nominal commands so that every gate's certificate holds.

    Parameters
    ----------
    dmap : object, or mapping of str to object
        Distance map with ``sample(points_gate (..., 3), certified: bool) -> MapSample``
        (fields distance (...,) [-1 in collision, else a lower bound >= 0], gradient
        (..., 3) unit in the gate frame, collision (...,) bool, in_map (...,) bool); or
        several such maps by name (``{"gate": gate_map, "pole": pole_map}``), each pose then
        naming its object's map (the ``maps`` argument of :meth:`filter` and :meth:`step`).
        The map named ``""`` (or the only one) serves the poses that name none.
    config : FilterConfig, optional

    Notes
    -----
    Every gate in view is sampled at the robot position expressed in that gate's frame;
    the gradient is rotated back to the world. Outside the map's box the map's documented
    conservative value is used (a lower bound of the true distance), so a gate always
    gives a row while it is in view. A state in collision with any gate (map collision flag, or d <= 0:
    contact, where the row 2 d g = 0 cannot act) gets status COLLISION and the
    command argmax_{|u| <= alpha} min_j g_j.u over the colliding gates j (alpha g/|g| for
    one gate; u = 0 if every such gradient is zero).
    """

    def __init__(self, dmap, config: FilterConfig | None = None):
        if isinstance(dmap, Mapping):
            maps = dict(dmap)
            if not maps:
                raise InputError("dmap: give at least one map", parameter="dmap")
            for name, m in maps.items():
                if not isinstance(name, str):
                    raise InputError(f"dmap: map names must be strings, got {name!r}", parameter="dmap")
                if not callable(getattr(m, "sample", None)):
                    raise InputError(f"dmap[{name!r}] must have a sample(points_gate, certified=...) method")
            #: the maps by name (None: the filter holds the one map ``dmap``)
            self.maps: dict | None = maps
            #: the map of poses that name none: the one named "" or the only one (None: each pose must name one)
            self.dmap = maps[""] if "" in maps else next(iter(maps.values())) if len(maps) == 1 else None
        else:
            if not callable(getattr(dmap, "sample", None)):
                raise InputError("dmap must have a sample(points_gate, certified=...) method")
            self.maps = None
            self.dmap = dmap
        self.config = FilterConfig() if config is None else config
        self._step_prep = None  # step's kernel arguments, made on its first call
        self._which = None  # step with several maps: the last maps argument and its map indices

    @property
    def map_names(self) -> tuple[str, ...]:
        """The names a pose's map may be given by, in index order (``("",)`` for a filter of one map)."""
        return ("",) if self.maps is None else tuple(self.maps)

    def _map_objects(self) -> tuple:
        return (self.dmap,) if self.maps is None else tuple(self.maps.values())

    def _map_index(self, maps, G: int) -> np.ndarray | None:
        """(G,) int64 index into :meth:`_map_objects` of each pose's map; None: every pose on ``dmap``."""
        if maps is None:
            if self.maps is not None and self.dmap is None:
                raise InputError(
                    f"this filter has several maps ({', '.join(map(repr, self.maps))}) and none named '': "
                    "give maps, one map name per pose",
                    parameter="maps",
                )
            return None
        if isinstance(maps, (str, bytes)) or len(maps) != G:
            raise InputError(f"maps must give one map name or index per pose ({G})", parameter="maps")
        names = self.map_names
        out = np.empty(G, np.int64)
        for j, m in enumerate(maps):
            if isinstance(m, str):
                if m not in names:
                    if m == "" and self.dmap is not None:  # the default map, when it has a name
                        out[j] = next(i for i, o in enumerate(self._map_objects()) if o is self.dmap)
                        continue
                    known = ", ".join(repr(n) for n in names)
                    raise InputError(f"maps[{j}]: no map named {m!r} (the filter has {known})", parameter="maps")
                out[j] = names.index(m)
            elif isinstance(m, (int, np.integer)) and not isinstance(m, bool) and 0 <= m < len(names):
                out[j] = int(m)
            else:
                raise InputError(
                    f"maps[{j}] must be a map name or an index < {len(names)}, got {m!r}", parameter="maps"
                )
        return out

    def _sample(self, position_world, gate_poses, active, which=None):
        """d (N, G), grad_world (N, G, 3), collision (N, G), in_map (N, G); only ``active`` entries are sampled.

        ``which`` (G,) gives each pose's map (:meth:`_map_index`); None: ``dmap`` for all.
        """
        N = position_world.shape[0]
        G = len(gate_poses)
        d = np.full((N, G), np.nan)
        grad = np.zeros((N, G, 3))
        coll = np.zeros((N, G), dtype=bool)
        inmap = np.zeros((N, G), dtype=bool)
        objects = self._map_objects() if which is not None else None
        for j, pose in enumerate(gate_poses):  # loop over gates, never over states
            if not isinstance(pose, GatePose):
                raise InputError(f"gate_poses[{j}] is not a GatePose")
            idx = np.flatnonzero(active[:, j])
            if len(idx) == 0:
                continue
            if pose.batch_shape == ():
                sub = pose
            elif pose.batch_shape == (len(idx),) and len(idx) != N:
                sub = pose  # given at the active states only
            elif pose.batch_shape == (N,):
                sub = pose[idx]
            else:
                raise InputError(f"gate_poses[{j}] has batch shape {pose.batch_shape}, not () or ({N},)")
            p_gate = np.broadcast_to(gate_from_world_points(position_world[idx], sub), (len(idx), 3))
            dmap = self.dmap if which is None else objects[which[j]]
            s = dmap.sample(p_gate, certified=self.config.certified)
            n = len(idx)
            inm = np.broadcast_to(np.asarray(s.in_map, dtype=bool), (n,))
            col = np.broadcast_to(np.asarray(s.collision, dtype=bool), (n,)) & inm
            dist = np.broadcast_to(np.asarray(s.distance, dtype=float), (n,))
            g = world_from_gate_vectors(np.broadcast_to(np.asarray(s.gradient, dtype=float), (n, 3)), sub)
            inmap[idx, j] = inm
            # contact (d == 0) is treated as collision: no row can push out along 2 d g = 0
            col = col | (inm & (dist <= 0))
            coll[idx, j] = col
            d[idx, j] = np.where(col, -1.0, dist)
            grad[idx, j] = g
        return d, grad, coll, inmap

    def filter(
        self, position_world, u_nominal_world, gate_poses: Sequence[GatePose], active=None, maps=None
    ) -> FilterResult:
        """Filter N states at once.

        Parameters
        ----------
        position_world : array_like, shape (N, 3)
            Robot positions, world frame, metres.
        u_nominal_world : array_like, shape (N, 3)
            Nominal commands, world frame, m/s.
        gate_poses : sequence of GatePose, length G >= 0
            One per gate in view; each single (shape ()) or batched with batch shape (N,)
            (one estimate per state, e.g. a replayed log) or, with ``active``, batch shape
            (n_j,): one estimate per state where gate j is active, in state order (what a
            replay has; it saves building poses nobody looks at).
        active : array_like of bool, shape (N, G), optional
            Which gates are in view at each state (default: all). An inactive gate gives
            no row and no collision at that state (a replayed log whose estimate of that
            gate is stale).
        maps : sequence of str or int, length G, optional
            With several maps (``SafetyFilter({"gate": ..., "pole": ...})``): the map of each
            pose, by name or index in ``map_names``. Default: every pose on the default map
            (the one map, or the one named ``""``).

        Returns
        -------
        FilterResult
        """
        blocks = self.filter_blocks(position_world, u_nominal_world, gate_poses, active, maps)  # checks
        N, G = np.shape(position_world)[0], len(gate_poses)
        if N <= _BLOCK_STATES:
            return next(blocks)[1]
        out = FilterResult(
            u=np.empty((N, 3)),
            modified=np.empty(N, bool),
            feasible=np.empty(N, bool),
            status=np.empty(N, np.int8),
            margin=np.empty(N),
            d=np.empty((N, G)),
            grad=np.empty((N, G, 3)),
            h=np.empty((N, G)),
        )
        in_map = np.empty((N, G), bool)
        for b, part in blocks:
            for whole, piece in zip(out, part, strict=True):
                whole[b] = piece
            in_map[b] = part.in_map
        return BatchFilterResult.of(out, in_map)

    def filter_blocks(self, position_world, u_nominal_world, gate_poses: Sequence[GatePose], active=None, maps=None):
        """:meth:`filter` block by block: yields ``(slice of states, FilterResult of them)``
        for consecutive blocks of at most 16,384 states (one block for N <= 16,384).

        Every state is filtered on its own, so the blocks change nothing but the size of
        the temporaries, which stay small and are reused (on some machines first-touch page
        faults on fresh whole-log temporaries cost more than the arithmetic); a caller that
        only reduces the results (a replay) never holds the per-gate arrays of all states.
        The arguments are those of :meth:`filter`, and are checked before the first block.
        """
        checked = self._checked(position_world, u_nominal_world, gate_poses, active)
        return self._blocks(*checked, gate_poses, self._map_index(maps, len(gate_poses)))

    def _checked(self, position_world, u_nominal_world, gate_poses, active):
        """The arrays x (N, 3), u0 (N, 3), active (N, G) of :meth:`filter`'s arguments, checked."""
        x = np.asarray(position_world, dtype=float)
        u0 = np.asarray(u_nominal_world, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise InputError(f"position_world must have shape (N, 3), got {x.shape}")
        if u0.shape != x.shape:
            raise InputError(f"u_nominal_world must have shape {x.shape}, got {u0.shape}")
        if not (np.isfinite(x).all() and np.isfinite(u0).all()):
            raise InputError("position_world or u_nominal_world contains NaN or infinite values")
        N, G = x.shape[0], len(gate_poses)
        if active is not None:
            act = np.asarray(active, dtype=bool)
            if act.shape != (N, G):
                raise InputError(f"active must have shape {(N, G)}, got {act.shape}")
        else:
            act = np.ones((N, G), dtype=bool)
        return x, u0, act

    def _blocks(self, x, u0, act, gate_poses, which=None):
        N, G = act.shape
        if N <= _BLOCK_STATES:
            yield slice(0, N), self._filter(x, u0, gate_poses, act, which)
            return
        sparse = [p.batch_shape not in ((), (N,)) for p in gate_poses]
        first = np.zeros(G, np.int64)  # per sparse pose: its entry for the block's first state
        for a in range(0, N, _BLOCK_STATES):
            b = min(a + _BLOCK_STATES, N)
            poses = []
            for j, p in enumerate(gate_poses):
                if sparse[j]:
                    n_j = int(act[a:b, j].sum())
                    poses.append(p[first[j] : first[j] + n_j])
                    first[j] += n_j
                else:
                    poses.append(p if p.batch_shape == () else p[a:b])
            yield slice(a, b), self._filter(x[a:b], u0[a:b], poses, act[a:b], which)

    def _filter(self, x, u0, gate_poses, act, which=None) -> FilterResult:
        """:meth:`filter` of validated arrays."""
        cfg = self.config
        N, G = x.shape[0], len(gate_poses)
        d, grad, coll, inmap = self._sample(x, gate_poses, act, which)
        rowok = act & ~coll
        # The cost grows with the rows per state: build and solve only as many rows as the
        # busiest state has live ones (live rows first, then void rows 0 >= 0).
        m_live = int(rowok.sum(axis=1).max()) if G else 0
        if m_live == 1:
            order = np.argmax(rowok, axis=1)[:, None]
        elif m_live < G:
            order = np.argsort(~rowok, axis=1, kind="stable")[:, :m_live]
        else:
            order = np.broadcast_to(np.arange(G), (N, G))
        live = np.take_along_axis(rowok, order, axis=1)
        A, b = sbc_rows(
            np.where(live, np.take_along_axis(d, order, axis=1), 0.0),
            np.take_along_axis(grad, order[..., None], axis=1),
            cfg,
        )
        A[~live] = 0.0  # void rows for gates not in view or in collision
        b[~live] = 0.0
        u, qst = solve_sbc_qp(A, b, u0, cfg.alpha_mps)
        status = qst.astype(np.int8)
        incoll = coll.any(axis=1)
        if incoll.any():
            ga = np.where(coll[incoll][..., None], grad[incoll], 0.0)
            u[incoll] = max_margin(ga, np.zeros(ga.shape[:2]), cfg.alpha_mps)
            status[incoll] = FilterStatus.COLLISION
        slack = A[..., 0] * u[:, None, 0] + A[..., 1] * u[:, None, 1] + A[..., 2] * u[:, None, 2] - b
        margin = np.where(live, slack, np.inf).min(axis=1) if m_live else np.full(N, np.inf)
        margin[incoll] = -np.inf
        R = cfg.radius_m
        h = np.where(coll, -np.inf, d * d - R * R)
        result = FilterResult(
            u=u,
            modified=status != FilterStatus.UNMODIFIED,
            feasible=(status == FilterStatus.UNMODIFIED) | (status == FilterStatus.MODIFIED),
            status=status,
            margin=margin,
            d=d,
            grad=grad,
            h=h,
        )
        return BatchFilterResult.of(result, inmap)

    def step(self, position_world, u_nominal_world, gate_poses: Sequence[GatePose], maps=None) -> FilterResult:
        """One state, for a control loop: :meth:`filter` of that state, in a few microseconds.

        Parameters
        ----------
        position_world : array_like, 3 numbers
            Robot position, world frame, metres.
        u_nominal_world : array_like, 3 numbers
            Nominal command, world frame, m/s.
        gate_poses : sequence of GatePose, length G >= 0
            The gates in view, each a single pose (batch shape ``()``; a pose of batch shape
            ``(1,)`` is accepted too, on the slower path).
        maps : sequence of str or int, length G, optional
            Each pose's map, as in :meth:`filter`.

        Returns
        -------
        FilterResult
            The fields of :meth:`filter` without the N axis: u (3,), modified, feasible,
            status (numpy scalars: bool, bool, int8), margin (float64), d (G,), grad (G, 3),
            h (G,).

        Notes
        -----
        The answer is that of ``filter`` with N = 1, bit for bit: a compiled kernel
        (``_step_kernels``) repeats every operation of the batched path in the same order (map
        lookup, rows, one-row closed form or enumeration of active sets, max-margin and
        collision commands). It is also that state's row of a larger batch, bit for bit,
        unless the batch took another path for all its rows (a state of the batch with a zero
        row, e.g. in collision, sends every row to the scaled normalisation; a state with
        fewer live rows than the busiest gets void rows): then they agree to rounding (tested
        to 1e-12), as blocks of a batch do.

        With a ``DistanceMap`` (``sample`` not overridden) and single poses the whole step is
        one compiled call, about 6 us with one gate and 10 us with four (docs/filter.md);
        another map is sampled by its own ``sample`` and only rows and QP are compiled. An
        input ``filter`` rejects (NaN or infinite x or u, a pose that is not a GatePose, a
        distance beyond float range, a speed above 1e100) raises filter's InputError (filter
        is run to report it). The first call in a process loads the kernel from numba's cache
        (compiles it on the very first run: about 13 s of CPU). The kernel releases the GIL.
        """
        prep = self._step_prep
        if prep is None or prep.dmap is not self.dmap or prep.maps is not self.maps or prep.config is not self.config:
            prep = self._prepare_step()
        x = np.asarray(position_world, dtype=np.float64)
        u0 = np.asarray(u_nominal_world, dtype=np.float64)
        if self.maps is not None or maps is not None:
            return self._step_maps(prep, x, u0, position_world, u_nominal_world, gate_poses, maps)
        buf = _single_pose_buffer(x, u0, gate_poses) if prep.on_map is not None else None
        if buf is not None:  # every pose single: the compiled lookup
            out, st, code = prep.on_map(buf, prep.consts, prep.dflat, prep.gflat)
            if code == 0:
                return _step_result(out, st, len(gate_poses))
            return self._rejected(position_world, u_nominal_world, gate_poses)
        return self._step_sampled(prep, position_world, u_nominal_world, gate_poses, None, None)

    def _step_sampled(self, prep, position_world, u_nominal_world, gate_poses, which, maps) -> FilterResult:
        """:meth:`step` on any map and pose shape: the maps' own sample, then the compiled rows and QP."""
        xb, ub, act = self._checked(
            np.reshape(position_world, (1, 3)), np.reshape(u_nominal_world, (1, 3)), gate_poses, None
        )
        d, grad, coll, _ = self._sample(xb, gate_poses, act, which)
        u, st, margin, h, code = prep.from_samples(d[0], grad[0], coll[0], np.array(ub[0]), prep.params)
        if code == 0:
            return FilterResult(u, _MODIFIED[st], _FEASIBLE[st], _STATUS[st], np.float64(margin), d[0], grad[0], h)
        return self._rejected(position_world, u_nominal_world, gate_poses, maps)

    def _step_maps(self, prep, x, u0, position_world, u_nominal_world, gate_poses, maps) -> FilterResult:
        """:meth:`step` with a map per pose: one compiled call when every map is a plain ``DistanceMap``."""
        key = (len(gate_poses), None if maps is None else tuple(maps), self.dmap)
        cached = self._which
        if cached is not None and cached[0] == key and cached[1] is prep:  # a control loop: the same maps each step
            which = cached[2]
        else:
            which = self._map_index(maps, len(gate_poses))
            if which is None:  # every pose on the default map
                default = next(i for i, m in enumerate(self._map_objects()) if m is self.dmap)
                which = np.full(len(gate_poses), default, np.int64)
            self._which = (key, prep, which)
        buf = _single_pose_buffer(x, u0, gate_poses) if prep.on_maps is not None else None
        if buf is not None:
            out, st, code = prep.on_maps(buf, prep.consts, prep.table, prep.dflat, prep.gflat, which)
            if code == 0:
                return _step_result(out, st, len(gate_poses))
            return self._rejected(position_world, u_nominal_world, gate_poses, maps)
        return self._step_sampled(prep, position_world, u_nominal_world, gate_poses, which, maps)

    #: The earlier name of :meth:`step` (the same method).
    filter_one = step

    def _prepare_step(self):
        """The kernels and their constant arguments for :meth:`step`, for the current map and config."""
        from ..maps.sample import DistanceMap
        from ._step_kernels import step_from_samples, step_on_map, step_on_maps

        cfg = self.config
        box = cfg.noise_box_mps
        kind = 1 if box is not None and any(box) else 2 if cfg.noise_ball_mps > 0 else 0
        # the constants as the batched path uses them (R * R as Python computes it)
        params = np.array(
            [
                float(cfg.gamma_per_s),
                float(cfg.radius_m * cfg.radius_m),
                float(cfg.alpha_mps),
                *(box if box is not None else (0.0, 0.0, 0.0)),
                float(cfg.noise_ball_mps),
                float(cfg.step_term_m2ps),
                kind,
            ]
        )
        on_map = consts = dflat = gflat = on_maps = table = None
        m = self.dmap

        def plain(m):
            return isinstance(m, DistanceMap) and type(m).sample is DistanceMap.sample

        if self.maps is not None:
            if all(plain(o) for o in self.maps.values()):
                consts, table, dflat, gflat = _maps_table(params, tuple(self.maps.values()), cfg.certified)
                on_maps = step_on_maps
            prep = _StepPrep(m, cfg, params, step_from_samples, None, consts, dflat, gflat, self.maps, on_maps, table)
            self._step_prep = prep
            return prep
        if plain(m):
            g = m.grid
            consts = np.concatenate(
                [
                    params,
                    np.asarray(g.origin_m, dtype=np.float64),
                    np.asarray(g.resolution_m, dtype=np.float64),
                    np.asarray(g.upper_m, dtype=np.float64),
                    [float(m.boundary_lower_m)],
                    np.asarray(g.shape, dtype=np.float64),
                    [1.0 if cfg.certified else 0.0],
                ]
            )
            dflat, gflat = m.distance.reshape(-1), m.gradient.reshape(-1, 3)
            on_map = step_on_map
        prep = _StepPrep(m, cfg, params, step_from_samples, on_map, consts, dflat, gflat)
        self._step_prep = prep
        return prep

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_step_prep"] = None  # kernels and views: made again where it is unpickled
        state["_which"] = None
        return state

    def _rejected(self, position_world, u_nominal_world, gate_poses, maps=None) -> FilterResult:
        """:meth:`filter` of one state, for an input the kernel refused: it raises filter's error."""
        x, u = np.reshape(position_world, (1, 3)), np.reshape(u_nominal_world, (1, 3))
        r = self.filter(x, u, gate_poses, maps=maps)
        return FilterResult(*(field[0] for field in r))


def _single_pose_buffer(x, u0, gate_poses) -> np.ndarray | None:
    """The step kernels' input ``[x, u0, p_1, q_1, ..., p_G, q_G]`` (6 + 7 G,), or None unless x and u0 are
    3-vectors and every pose is a single GatePose (the other shapes take the sampled path)."""
    if x.shape != (3,) or u0.shape != (3,):
        return None
    parts = [x, u0]
    for p in gate_poses:
        if not isinstance(p, GatePose) or p.position_m.ndim != 1 or p.quaternion_wxyz.ndim != 1:
            return None
        parts += (p.position_m, p.quaternion_wxyz)
    return np.concatenate(parts)


def _step_result(out: np.ndarray, st: int, G: int) -> FilterResult:
    """A step kernel's output ``[u (3), margin, d (G), grad (3 G), h (G)]`` and status code as a FilterResult."""
    return FilterResult(
        out[0:3],
        _MODIFIED[st],
        _FEASIBLE[st],
        _STATUS[st],
        out[3],
        out[4 : 4 + G],
        out[4 + G : 4 + 4 * G].reshape(G, 3),
        out[4 + 4 * G :],
    )


class _StepPrep(NamedTuple):
    """What :meth:`SafetyFilter.step` needs, made once per (map, config); see ``_step_kernels``."""

    dmap: object
    config: FilterConfig
    params: np.ndarray  # (9,) the rows' constants
    from_samples: object  # kernel: rows + QP from map samples
    on_map: object  # kernel: the whole step on a DistanceMap (None for another map)
    consts: np.ndarray | None  # (23,) params + the map's grid; several maps: (10,) params + certified
    dflat: np.ndarray | None  # several maps: all maps' values, one after the other
    gflat: np.ndarray | None
    maps: dict | None = None  # the filter's maps (None: one map)
    on_maps: object = None  # kernel: the whole step with a map per pose (several DistanceMaps)
    table: np.ndarray | None = None  # (k, 14) per map: its grid and where its values start


def _maps_table(params: np.ndarray, maps: tuple, certified: bool):
    """The constants of ``step_on_maps`` for several DistanceMaps: consts (10,), table (k, 14), dflat, gflat."""
    consts = np.concatenate([params, [1.0 if certified else 0.0]])
    rows, offset = [], 0
    for m in maps:
        g = m.grid
        rows.append(
            np.concatenate(
                [
                    np.asarray(g.origin_m, dtype=np.float64),
                    np.asarray(g.resolution_m, dtype=np.float64),
                    np.asarray(g.upper_m, dtype=np.float64),
                    [float(m.boundary_lower_m)],
                    np.asarray(g.shape, dtype=np.float64),
                    [float(offset)],
                ]
            )
        )
        offset += m.distance.size
    if len(maps) == 1:  # no copy of the values of one map
        dflat, gflat = maps[0].distance.reshape(-1), maps[0].gradient.reshape(-1, 3)
    else:
        dflat = np.concatenate([m.distance.reshape(-1) for m in maps])
        gflat = np.concatenate([m.gradient.reshape(-1, 3) for m in maps])
    return consts, np.array(rows), dflat, gflat


# numpy scalars of a batch's row, by status
_STATUS = tuple(np.int8(s) for s in FilterStatus)
_MODIFIED = tuple(np.bool_(s != FilterStatus.UNMODIFIED) for s in FilterStatus)
_FEASIBLE = tuple(np.bool_(s in (FilterStatus.UNMODIFIED, FilterStatus.MODIFIED)) for s in FilterStatus)
