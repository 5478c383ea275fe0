"""SafetyFilter.step, the one-state path of a control loop: the batched filter's answer, bit for bit.

On a real map (the compiled lookup) and on the analytic stand-ins (the map's own ``sample``),
for random states, commands, gate poses and 0-4 gates, every configuration of the rows; the
inputs the batched path rejects are rejected with its error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic_maps import BoxMap, SphereMap
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sbc_cli.errors import InputError
from sbc_cli.filter.barrier import FilterConfig, FilterStatus, SafetyFilter
from sbc_cli.frames import GatePose, gate_from_world_points, world_from_gate_vectors
from sbc_cli.gate import GateSpec
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap

CONFIGS = [
    FilterConfig(),
    FilterConfig(gamma_per_s=2, radius_m=0.5, alpha_mps=2.0, noise_box_mps=(0.1, 0.2, 0.05)),
    FilterConfig(gamma_per_s=10.0, alpha_mps=3.0, noise_ball_mps=0.3, dt_s=0.05, semiconvexity_per_m=2.0),
    FilterConfig(radius_m=0.2, alpha_mps=1.0, noise_box_mps=(0.5, 0.5, 0.5), certified=False),
]


@pytest.fixture(scope="module")
def dmap(tmp_path_factory) -> DistanceMap:
    out = tmp_path_factory.mktemp("step") / "gate.h5"
    build_map(out, gate=GateSpec(), resolution_m=0.1, bounds_m=[-2.0, 2.0, -2.5, 2.5, -2.5, 2.5])
    return DistanceMap.load(out)


def assert_same(one, batch_row, exact=True):
    """Every field equal to the batch's row (value, NaN, dtype and shape); u and margin to 1e-12 if not exact."""
    for name, a, b in zip(one._fields, one, batch_row, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        if not exact and name in ("u", "margin"):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
        else:
            assert np.array_equal(a, b, equal_nan=True), (name, a, b)


def row(r, k):
    return type(r)(*(f[k] for f in r))


# gates near the origin and states around them: every status occurs (about 2 % collisions,
# 5-10 % infeasible with several gates), and commands both inside and beyond alpha
coords = st.floats(-2.5, 2.5, allow_nan=False)
speeds = st.floats(-4.0, 4.0, allow_nan=False)
vec3 = st.tuples(coords, coords, coords)
quats = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: math.hypot(*q) > 0.1)
poses = st.lists(st.tuples(st.tuples(*[st.floats(-0.6, 0.6)] * 3), quats), min_size=0, max_size=4)


def gate_poses(drawn):
    return [GatePose(np.array(t), np.array(q)) for t, q in drawn]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(vec3, st.tuples(speeds, speeds, speeds), poses, st.sampled_from(range(len(CONFIGS))))
def test_step_equals_filter_on_a_map(dmap, x, u, drawn, c):
    f = SafetyFilter(dmap, CONFIGS[c])
    g = gate_poses(drawn)
    assert_same(f.step(x, u, g), row(f.filter(np.array([x]), np.array([u]), g), 0))


@settings(max_examples=150, deadline=None)
@given(vec3, st.tuples(speeds, speeds, speeds), poses, st.sampled_from(range(len(CONFIGS))), st.booleans())
def test_step_equals_filter_on_other_maps(x, u, drawn, c, box):
    # a map that is not a DistanceMap: sampled by its own sample(), the rows and QP compiled
    f = SafetyFilter(BoxMap(half_m=(0.1, 1.0, 0.8)) if box else SphereMap(radius_m=0.4), CONFIGS[c])
    g = gate_poses(drawn)
    assert_same(f.step(x, u, g), row(f.filter(np.array([x]), np.array([u]), g), 0))


@pytest.mark.parametrize("c", range(len(CONFIGS)))
@pytest.mark.parametrize("G", [1, 2, 4])
def test_step_equals_the_rows_of_a_batch(dmap, c, G):
    """A batch's row is step's answer: exactly where the batch's rows all took the same path
    as the state alone (no collision, no zero gradient), else u and margin to rounding."""
    rng = np.random.default_rng(10 * c + G)
    N = 400
    x = rng.uniform(-2.5, 2.5, (N, 3))
    u = rng.normal(0, 3, (N, 3))
    g = [GatePose(rng.normal(0, 0.5, 3), rng.normal(size=4)) for _ in range(G)]
    f = SafetyFilter(dmap, CONFIGS[c])
    r = f.filter(x, u, g)
    for k in range(N):
        assert_same(f.step(x[k], u[k], g), row(r, k), exact=False)
    # the states without collision or zero gradient, as a batch of their own: exact
    keep = (r.status != FilterStatus.COLLISION) & (np.abs(r.grad).sum(axis=2) > 0).all(axis=1)
    clean = f.filter(x[keep], u[keep], g)
    assert keep.sum() > N / 4
    for k, i in enumerate(np.flatnonzero(keep)):
        assert_same(f.step(x[i], u[i], g), row(clean, k))
    assert len(set(r.status.tolist())) >= 2  # not a trivial batch


def test_collision_contact_and_escape(dmap):
    f = SafetyFilter(dmap, FilterConfig(alpha_mps=2.0))
    bar = [0.0, 0.0, 0.9]  # inside the top bar
    two = [GatePose.identity(), GatePose.from_yaw([0.0, 0.0, 0.05], 0.2)]
    for x, g in [(bar, [GatePose.identity()]), (bar, two), ([0.0, 0.0, 0.0], two), ([0.0, 0.75, 0.0], two)]:
        one = f.step(x, [1.0, 0.0, 0.0], g)
        assert_same(one, row(f.filter(np.array([x]), np.array([[1.0, 0.0, 0.0]]), g), 0))
    one = f.step(bar, [1.0, 0.0, 0.0], [GatePose.identity()])
    assert one.status == FilterStatus.COLLISION and one.margin == -np.inf and one.h[0] == -np.inf
    np.testing.assert_allclose(np.linalg.norm(one.u), 2.0)


def test_no_gate_and_out_of_the_map(dmap):
    f = SafetyFilter(dmap, FilterConfig(alpha_mps=2.0))
    for x, u in [([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]), ([0.0, 0.0, 0.0], [3.0, 0.0, 0.0]), ([30.0, 5, 1], [-9.0, 0, 0])]:
        for g in ([], [GatePose.identity()]):
            assert_same(f.step(x, u, g), row(f.filter(np.array([x]), np.array([u]), g), 0))
    one = f.step([0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [])
    assert one.status == FilterStatus.MODIFIED and one.d.shape == (0,) and one.grad.shape == (0, 3)


def test_filter_one_is_step_and_inputs_are_flexible(dmap):
    assert SafetyFilter.filter_one is SafetyFilter.step
    f = SafetyFilter(dmap)
    g = [GatePose.from_yaw([1.0, 0.0, 0.0], 0.3)]
    ref = f.step(np.array([0.2, 0.1, 0.0]), np.array([2.0, 0.0, 0.0]), g)
    # lists, ints, (1, 3) shapes, read-only and strided arrays: all the same state
    x = np.array([[0.2, 9.0], [0.1, 9.0], [0.0, 9.0]])[:, 0]
    ro = np.array([2.0, 0.0, 0.0])
    ro.setflags(write=False)
    for args in [([0.2, 0.1, 0.0], [2, 0, 0]), ([[0.2, 0.1, 0.0]], [[2.0, 0.0, 0.0]]), (x, ro)]:
        assert_same(f.step(*args, g), ref)
    # poses of batch shape (1,) (a slice of a log's poses): the map's own sample, same answer
    batched = [GatePose(np.array([[1.0, 0.0, 0.0]]), g[0].quaternion_wxyz[None])]
    assert_same(f.step([0.2, 0.1, 0.0], [2.0, 0.0, 0.0], batched), ref)


def test_a_new_config_or_map_is_used(dmap):
    f = SafetyFilter(dmap, FilterConfig(alpha_mps=1.0))
    g = [GatePose.identity()]
    assert np.linalg.norm(f.step([1.0, 0, 0], [-3.0, 0, 0], g).u) <= 1.0
    f.config = FilterConfig(alpha_mps=2.5)
    assert_same(f.step([1.0, 0, 0], [-3.0, 0, 0], g), row(f.filter(np.array([[1.0, 0, 0]]), [[-3.0, 0, 0]], g), 0))
    f.dmap = SphereMap(radius_m=0.3)
    assert_same(f.step([1.0, 0, 0], [-3.0, 0, 0], g), row(f.filter(np.array([[1.0, 0, 0]]), [[-3.0, 0, 0]], g), 0))


def _errors(call):
    try:
        call()
    except InputError as e:
        return str(e)
    return None


@pytest.mark.parametrize(
    "x, u, g",
    [
        ([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0], "one"),
        ([0.0, 0.0, 0.0], [1.0, np.inf, 0.0], "one"),
        ([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0], "none"),  # the state is checked before the poses
        ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], "none"),
        ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], "batch2"),
        ([1e200, 0.0, 0.0], [1.0, 0.0, 0.0], "one"),  # d^2 overflows: a row the QP rejects
        ([0.0, 0.0, 0.0], [1e101, 0.0, 0.0], "one"),  # a speed the QP rejects
    ],
)
def test_rejected_inputs_raise_the_batched_paths_error(dmap, x, u, g):
    f = SafetyFilter(dmap)
    rng = np.random.default_rng(0)
    poses = {
        "one": [GatePose.identity()],
        "none": [GatePose.identity(), None],
        "batch2": [GatePose(rng.normal(size=(2, 3)), rng.normal(size=(2, 4)))],
    }[g]
    batched = _errors(lambda: f.filter(np.array([x]), np.array([u]), poses))
    assert batched is not None
    assert _errors(lambda: f.step(x, u, poses)) == batched
    assert _errors(lambda: SafetyFilter(SphereMap(), f.config).step(x, u, poses)) == _errors(
        lambda: SafetyFilter(SphereMap(), f.config).filter(np.array([x]), np.array([u]), poses)
    )


def test_degenerate_quaternions(dmap):
    # a zero or NaN quaternion is refused when the pose is made, for both paths alike
    for q in ([0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0]):
        with pytest.raises(InputError, match="quaternion_wxyz"):
            GatePose([0.0, 0.0, 0.0], q)
    # one made around the check (as GatePose.__getitem__ makes poses) behaves as in filter:
    # a zero quaternion gives R = I, a NaN one a NaN rotation, hence filter's InputError
    f = SafetyFilter(dmap)
    for q in ([0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0]):
        pose = object.__new__(GatePose)
        object.__setattr__(pose, "position_m", np.array([0.5, 0.0, 0.0]))
        object.__setattr__(pose, "quaternion_wxyz", np.array(q))
        object.__setattr__(pose, "_R_cache", None)
        args = ([0.0, 0.2, 0.0], [1.0, 0.0, 0.0], [pose])
        batched = _errors(lambda args=args: f.filter(np.array([args[0]]), np.array([args[1]]), args[2]))
        assert _errors(lambda args=args: f.step(*args)) == batched
        if batched is None:
            assert_same(f.step(*args), row(f.filter(np.array([args[0]]), np.array([args[1]]), args[2]), 0))


def test_closed_loop_with_step_is_the_batched_loop(dmap):
    """x[k+1] = x[k] + dt u*[k] towards a gate, 300 steps: the same trajectory either way."""
    f = SafetyFilter(dmap, FilterConfig(gamma_per_s=10.0, alpha_mps=3.0, noise_box_mps=(0.1, 0.1, 0.1), dt_s=0.02))
    g = [GatePose.from_yaw([3.0, 0.3, 0.2], 0.4), GatePose.from_yaw([5.5, -0.5, 0.0], -0.3)]
    xs = xb = np.array([0.0, 0.6, 0.85])  # aimed at the first gate's top bar
    statuses = set()
    for _ in range(300):
        to = np.array([7.0, 0.0, 0.8])
        r1 = f.step(xs, 3.0 * (to - xs) / np.linalg.norm(to - xs), g)
        r2 = f.filter(xb[None], (3.0 * (to - xb) / np.linalg.norm(to - xb))[None], g)
        assert_same(r1, row(r2, 0))
        statuses.add(int(r1.status))
        xs, xb = xs + 0.02 * r1.u, xb + 0.02 * r2.u[0]
    assert FilterStatus.MODIFIED in statuses and FilterStatus.UNMODIFIED in statuses


def test_frames_sum_order_the_kernel_repeats():
    """The kernel adds R^T v in order and R v as (t0 + t2) + t1, as numpy's einsum does in
    sbc_cli.frames here. If this fails, numpy changed its einsum: step then differs from
    filter by rounding (update filter/_step_kernels.py's two sums)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        pose = GatePose(rng.normal(size=3), rng.normal(size=4))
        R = pose.rotation
        v = rng.normal(size=(1, 3)) * 10 ** rng.uniform(-3, 3)
        w = (v - pose.position_m)[0]
        assert np.array_equal(
            gate_from_world_points(v, pose)[0], [R[0, a] * w[0] + R[1, a] * w[1] + R[2, a] * w[2] for a in range(3)]
        )
        g = v[0]
        assert np.array_equal(
            world_from_gate_vectors(v, pose)[0], [(R[a, 0] * g[0] + R[a, 2] * g[2]) + R[a, 1] * g[1] for a in range(3)]
        )
